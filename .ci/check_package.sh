#!/usr/bin/env bash
# Release check (`make package-check`, run by .ci/run): build the sdist and
# the wheel, install the wheel into a fresh virtual environment with the
# core dependencies only, check its metadata, then run the test suite from
# the unpacked sdist against the installed wheel (tests of optional extras
# skip themselves). Proves that a user's `pip install` works and that the
# sdist carries everything its tests need (conftest.py, helpers).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
HOST_PYTHON=${PYTHON:-python3}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

"$PY" -m build -q --outdir "$work/dist" . >"$work/build.log" 2>&1 || { cat "$work/build.log"; exit 1; }
if grep -qi "SetuptoolsDeprecationWarning\|license.*deprecated" "$work/build.log"; then
    grep -i -A3 "warning" "$work/build.log"; echo "the build warns (above)"; exit 1
fi
"$HOST_PYTHON" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q "$work"/dist/*.whl "pytest>=7" "hypothesis>=6.80" \
    "pytest-xdist>=3" >"$work/install.log" 2>&1 || { cat "$work/install.log"; exit 1; }

# Outside the checkout: its scgp_robust/ and egg-info must not shadow the wheel.
cd "$work"
"$work/venv/bin/python" - <<'PYCHECK'
import importlib.metadata as md
import pathlib

import scgp_robust

meta = md.metadata("scgp_robust")
assert meta["License-Expression"] == "BSD-3-Clause", meta["License-Expression"]
files = [str(f) for f in md.files("scgp_robust")]
assert any(f.endswith("licenses/LICENSE") for f in files), "LICENSE missing from the wheel"
assert (pathlib.Path(scgp_robust.__file__).parent / "py.typed").is_file(), "py.typed missing"
assert scgp_robust.__version__ == md.version("scgp_robust")
print(f"wheel ok: scgp_robust {scgp_robust.__version__}, {meta['License-Expression']}")
PYCHECK
"$work/venv/bin/scgp-robust" --version
cd - >/dev/null

tar xzf "$work"/dist/*.tar.gz -C "$work"
sdist=$(find "$work" -maxdepth 1 -type d -name 'scgp_robust-*' | head -n 1)
for f in LICENSE CHANGELOG.md tests/conftest.py tests/_reliability_cases.py examples docs; do
    [ -e "$sdist/$f" ] || { echo "sdist lacks $f"; exit 1; }
done
# The pytest script (not `python -m pytest`) keeps the sdist's own source
# folder off sys.path, so the tests import the installed wheel.
cd "$sdist"
"$work/venv/bin/pytest" -q -n 2 -p no:cacheprovider -m "not slow" tests
