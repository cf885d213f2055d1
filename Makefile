# Reflection Morphing: developer commands. `make demo` and `make test` set up first if needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup test test-slow bench demo mirrors build docs clean

setup: $(STAMP)

$(STAMP): requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	touch $@

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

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
