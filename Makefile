# BIMLoc: `make demo` and `make test` set everything up on a fresh Debian machine with CPython 3.11
# (stack 3.11: Blender 4.2-5.0) and, for `make test`, CPython 3.13 (stack 3.13: Blender 5.1-5.3).
PYTHON_311 ?= $(shell command -v python3.11 2>/dev/null)
PYTHON_313 ?= $(shell tools/find_python313.sh)
VENV := .venv
PY := $(VENV)/bin/python
UV_VERSION := 0.13.8
STAMP := $(VENV)/.installed
LOCK := requirements/lock.txt
LTS_VENV := .venv-lts
VENV_313 := .venv-313
PY_313 := $(VENV_313)/bin/python
STAMP_313 := $(VENV_313)/.installed
LOCK_313 := requirements/lock-313.txt
B52_VENV := .venv-52
export BLENDER_USER_RESOURCES ?= $(CURDIR)/out/blender-user

.PHONY: env env-313 sysdeps demo test test-311 test-313 test-fast test-blender-lts test-blender-52 bench \
	bench-313 lint lock clean extension fuzz

env: sysdeps $(STAMP)

env-313: sysdeps $(STAMP_313)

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

$(STAMP_313): $(LOCK_313)
	@if [ -z "$(PYTHON_313)" ]; then \
	  echo "error: CPython 3.13 is required for stack 3.13 (bpy 5.1-5.3 ship cp313 wheels only): install it with 'pyenv install 3.13.0' (found as \$$(pyenv root)/versions/3.13.0/bin/python3.13) or put python3.13 on PATH, or set PYTHON_313=/path/to/python3.13" >&2; exit 1; fi
	@[ -x $(PY_313) ] || $(PYTHON_313) -m venv $(VENV_313)
	@$(PY_313) -m pip install -q --disable-pip-version-check uv==$(UV_VERSION)
	$(VENV_313)/bin/uv pip install -q --python $(PY_313) -r $(LOCK_313)
	@touch $(STAMP_313)

# Both locks from their inputs; the 5.2 test lock follows lock-313 except for bpy.
lock: env
	@mkdir -p out
	$(VENV)/bin/uv pip compile requirements/test.in --python-version 3.11 -o $(LOCK)
	$(VENV)/bin/uv pip compile requirements/test-313.in --python-version 3.13 -o $(LOCK_313)
	grep -v '^bpy==' $(LOCK_313) > out/lock-313-no-bpy.txt
	$(VENV)/bin/uv pip compile requirements/blender-52.in --python-version 3.13 -c out/lock-313-no-bpy.txt \
	  -o requirements/blender-52.txt

demo: env
	$(PY) -m bimloc_addon demo --out out/demo

# Every CI run: the whole suite on both stacks, then the Blender-facing tests on bpy 4.2 LTS and bpy 5.2.
# A failing part does not stop the others (-k); make still exits non-zero. Each Blender gets its own user folder.
test:
	@$(MAKE) --no-print-directory -k test-311 test-313 test-blender-lts test-blender-52

test-311: env
	$(PY) -m pytest -q

test-313: env-313
	BLENDER_USER_RESOURCES=$(BLENDER_USER_RESOURCES)-313 $(PY_313) -m pytest -q

test-fast: env
	$(PY) -m pytest -q -m "not slow and not blender"

# The oldest supported Blender: run the Blender-facing tests against the 4.2 LTS module.
test-blender-lts: sysdeps
	@[ -x $(LTS_VENV)/bin/python ] || $(PYTHON_311) -m venv $(LTS_VENV)
	@$(LTS_VENV)/bin/python -m pip install -q --disable-pip-version-check uv==$(UV_VERSION)
	$(LTS_VENV)/bin/uv pip install -q --python $(LTS_VENV)/bin/python -r requirements/blender-lts.txt
	BLENDER_USER_RESOURCES=$(BLENDER_USER_RESOURCES)-lts $(LTS_VENV)/bin/python -m pytest -q -m blender

# A Blender 5.1/5.2 release on stack 3.13: the Blender-facing tests against bpy 5.2.
test-blender-52: env-313
	@[ -x $(B52_VENV)/bin/python ] || $(PYTHON_313) -m venv $(B52_VENV)
	@$(B52_VENV)/bin/python -m pip install -q --disable-pip-version-check uv==$(UV_VERSION)
	$(B52_VENV)/bin/uv pip install -q --python $(B52_VENV)/bin/python -r requirements/blender-52.txt
	BLENDER_USER_RESOURCES=$(BLENDER_USER_RESOURCES)-52 $(B52_VENV)/bin/python -m pytest -q -m blender

# One extension zip per platform (Linux x86-64, Windows x64, macOS arm64) in dist/, wheels bundled.
extension: env
	$(PY) tools/build_extension.py --out dist

# ~10 minutes of property-based fuzzing of every reader; crash files go to tests/fuzz_corpus/ (replayed by make test).
fuzz: env
	$(PY) tools/fuzz.py --minutes 10

bench: env
	$(PY) -m bench

bench-313: env-313
	$(PY_313) -m bench

lint: env
	$(VENV)/bin/ruff check .

clean:
	rm -rf out
