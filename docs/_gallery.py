"""sphinx-gallery hooks for ``examples/`` (see conf.py).

Each example writes its figures as PNG files under ``--out`` instead of
leaving matplotlib figures open, so a run gets a fresh folder per example
(`ResetArgv`) and `PngScraper` shows what appeared in it. Both are class
instances with a stable ``repr``, so Sphinx can pickle and cache the config.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

_OUT_ROOT = Path(tempfile.mkdtemp(prefix="scgp_docs_"))


def example_out(script: str) -> Path:
    """The --out folder of one example's run."""
    return _OUT_ROOT / Path(script).stem


class ResetArgv:
    """``sys.argv`` of an example: its own --out folder (line_fitting: its PNG file)."""

    def __repr__(self) -> str:
        return "ResetArgv"

    def __call__(self, gallery_conf: dict, script_vars: dict) -> list[str]:
        out = example_out(script_vars["src_file"])
        out.mkdir(parents=True, exist_ok=True)
        if Path(script_vars["src_file"]).stem == "line_fitting":
            return ["--out", str(out / "line_fitting.png"), "--trials", "200"]
        return ["--out", str(out)]


class PngScraper:
    """Copy the PNG files an example wrote into the gallery's image slots."""

    def __repr__(self) -> str:
        return "PngScraper"

    def __call__(self, block: object, block_vars: dict, gallery_conf: dict) -> str:
        from sphinx_gallery.scrapers import figure_rst

        out = example_out(block_vars["src_file"])
        shown = block_vars.setdefault("_scgp_shown", set())
        new = sorted(p for p in out.glob("**/*.png") if p not in shown)
        paths = []
        for png, target in zip(new, block_vars["image_path_iterator"], strict=False):
            shutil.copyfile(png, target)
            shown.add(png)
            paths.append(target)
        return figure_rst(paths, gallery_conf["src_dir"])
