"""Sphinx configuration: API reference from the numpydoc docstrings, gallery from examples/.

Built by ``make docs`` with warnings as errors (``-W``). By default the
gallery renders the scripts of ``examples/`` without running them, so that
the reference builds in seconds; ``make docs RUN_EXAMPLES=1`` (environment
``SCGP_DOCS_RUN_EXAMPLES=1``) runs each one (about a minute in all) and shows
the PNG figures it writes to its ``--out`` (an example that fails is then a
build error).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import scgp_robust

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _gallery import PngScraper, ResetArgv  # noqa: E402 - needs the path above

os.environ.setdefault("MPLBACKEND", "Agg")

project = "scgp_robust"
author = "the scgp_robust authors"
copyright = "2026, the scgp_robust authors"
release = scgp_robust.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.viewcode",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
]

autosummary_generate = True
# Module pages list what each module exports (__all__), not its private helpers.
autosummary_ignore_module_all = False
autodoc_default_options = {"members": True, "inherited-members": False}
# Optional extras are imported lazily by the adapters; nothing to mock.
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

intersphinx_mapping = {}  # no network at build time: no cross-project links

RUN_EXAMPLES = os.environ.get("SCGP_DOCS_RUN_EXAMPLES", "0") == "1"
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r".*" if RUN_EXAMPLES else r"^$",
    "plot_gallery": "True" if RUN_EXAMPLES else "False",
    "reset_argv": ResetArgv(),
    "image_scrapers": (PngScraper(),),
    "download_all_examples": False,
    "show_signature": False,
}

exclude_patterns = ["_build", "ARCHITECTURE.md"]
html_theme = "alabaster"
html_static_path: list[str] = []


def _skip_sklearn_request_methods(app, what, name, obj, skip, options):
    """scikit-learn generates ``set_*_request`` methods whose docstrings link into
    scikit-learn's own glossary; they are documented there, not here."""
    if name.startswith("set_") and name.endswith("_request"):
        return True
    return skip


def setup(app):
    app.connect("autodoc-skip-member", _skip_sklearn_request_methods)
