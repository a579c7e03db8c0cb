# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create the virtual environment and install everything first.
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
OUT ?= demo_out

.PHONY: demo test install system-deps lint bench clean docs package-check

demo: install
	$(VENV)/bin/scgp-robust demo --out $(OUT)

test: install
	$(PY) -m pytest -q -n 2
	$(VENV)/bin/ruff check .

lint: install
	$(VENV)/bin/ruff check .

# API reference and example gallery (Sphinx, numpydoc, sphinx-gallery: the
# `docs` extra), warnings as errors; output in docs/_build/html.
# `make docs RUN_EXAMPLES=1` also runs the examples and shows their figures.
RUN_EXAMPLES ?= 0
DOCS_GENERATED := docs/_build docs/auto_examples docs/api/generated docs/sg_execution_times.rst
docs: $(VENV)/.docs-installed
	rm -rf $(DOCS_GENERATED)
	MPLBACKEND=Agg SCGP_DOCS_RUN_EXAMPLES=$(RUN_EXAMPLES) \
		$(PY) -m sphinx -W --keep-going -q -b html docs docs/_build/html
	@echo "docs: docs/_build/html/index.html"

$(VENV)/.docs-installed: $(VENV)/.installed
	$(PY) -m pip install -q -e '.[docs]'
	touch $@

# Release check: build sdist + wheel, install the wheel in a fresh venv,
# run the tests from the unpacked sdist (.ci/check_package.sh).
package-check: install
	PY=$(PY) PYTHON=$(PYTHON) bash .ci/check_package.sh

# Open3D's wheel links against libusb; Debian/Ubuntu ship it as libusb-1.0-0.
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
		if command -v apt-get >/dev/null 2>&1; then \
			SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
			$$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0; \
		else echo "install libusb-1.0 with your package manager (needed by Open3D)"; fi; \
	fi

$(VENV)/.installed: pyproject.toml setup.py scgp_robust/_native/lean.cpp
	$(MAKE) system-deps
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[all]'
	touch $@

install: $(VENV)/.installed

bench: install
	$(PY) benchmarks/line_vs_ransac.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache .hypothesis build dist $(DOCS_GENERATED)
