# BIMLoc: `make demo` and `make test` set everything up on a fresh Debian machine with CPython 3.11.
PYTHON_311 ?= $(shell command -v python3.11 2>/dev/null)
VENV := .venv
PY := $(VENV)/bin/python
UV_VERSION := 0.13.8
STAMP := $(VENV)/.installed
LOCK := requirements/lock.txt
LTS_VENV := .venv-lts
export BLENDER_USER_RESOURCES ?= $(CURDIR)/out/blender-user

.PHONY: env sysdeps demo test test-fast test-blender-lts bench lint lock clean extension fuzz

env: sysdeps $(STAMP)

sysdeps:
	@bash tools/sysdeps.sh

$(STAMP): $(LOCK)
	@if [ -z "$(PYTHON_311)" ]; then \
	  echo "error: CPython 3.11 is required (bpy 5.0 ships cp311 wheels only); install python3.11 or set PYTHON_311=/path/to/python3.11" >&2; exit 1; fi
	@$(PYTHON_311) -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' || \
	  { echo "error: $(PYTHON_311) is not CPython 3.11" >&2; exit 1; }
	@[ -x $(PY) ] || $(PYTHON_311) -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check uv==$(UV_VERSION)
	$(VENV)/bin/uv pip install -q --python $(PY) -r $(LOCK)
	@touch $(STAMP)

lock:
	$(VENV)/bin/uv pip compile requirements/test.in --python-version 3.11 -o $(LOCK)

demo: env
	$(PY) -m bimloc_addon demo --out out/demo

test: env
	$(PY) -m pytest -q

test-fast: env
	$(PY) -m pytest -q -m "not slow and not blender"

# The oldest supported Blender: run the Blender-facing tests against the 4.2 LTS module.
test-blender-lts: sysdeps
	@[ -x $(LTS_VENV)/bin/python ] || $(PYTHON_311) -m venv $(LTS_VENV)
	@$(LTS_VENV)/bin/python -m pip install -q --disable-pip-version-check uv==$(UV_VERSION)
	$(LTS_VENV)/bin/uv pip install -q --python $(LTS_VENV)/bin/python -r requirements/blender-lts.txt
	$(LTS_VENV)/bin/python -m pytest -q -m blender

# One extension zip per platform (Linux x86-64, Windows x64, macOS arm64) in dist/, wheels bundled.
extension: env
	$(PY) tools/build_extension.py --out dist

# ~10 minutes of property-based fuzzing of every reader; crash files go to tests/fuzz_corpus/ (replayed by make test).
fuzz: env
	$(PY) tools/fuzz.py --minutes 10

bench: env
	$(PY) -m bench

lint: env
	$(VENV)/bin/ruff check .

clean:
	rm -rf out
