# Reflection Morphing: developer commands. `make demo` and `make test` set up first if needed.
# The default version's interpreter: Python 3.13 (bpy 5.3.1 has no wheel for another), from pyenv
# where the machine has it, else python3.13 on PATH.
PYTHON ?= $(or $(shell ls -d "$$(pyenv root 2>/dev/null)"/versions/3.13.*/bin/python3.13 2>/dev/null | sort -V | tail -n 1),$(shell command -v python3.13))
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup test test-slow test-matrix bench demo mirrors build docs clean

setup: $(STAMP)

$(STAMP): requirements.txt
	@test -n "$(PYTHON)" || { echo "make: Python 3.13 not found (pyenv install 3.13, or make PYTHON=/path/to/python3.13)" >&2; exit 1; }
	$(PYTHON) -m venv --clear $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	touch $@

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

# The default suite and a short demo on every supported Blender, one venv each in .venvs/.
test-matrix:
	python3 tools/test_matrix.py

bench: setup
	$(PY) -m benchmarks

demo: setup
	$(PY) -m validation.demo

mirrors: setup
	$(PY) -m validation.mirrors

build: setup
	$(PY) tools/build_extension.py

docs: setup
	$(PY) tools/make_doc_images.py

clean:
	rm -rf out dist
