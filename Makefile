# Two entry points, both safe on a fresh clone:
#   make demo  -> .venv with vatools, then `vatools demo`
#   make test  -> .venv with the test extras, then the whole suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
# A pinned torch is a CPU wheel on the project's machines; an unpinned one pulls a multi-GB CUDA build.
TORCH_VERSION ?= 2.13.0

.PHONY: demo test clean

$(PY):
	$(PYTHON) -m venv $(VENV)

$(VENV)/.torch-ready: | $(PY)
	$(PY) -c "import torch" 2>/dev/null || $(PIP) install "torch==$(TORCH_VERSION)"
	touch $@

$(VENV)/.demo-ready: pyproject.toml $(VENV)/.torch-ready
	$(PIP) install -e ".[torch,plot]"
	touch $@

$(VENV)/.test-ready: pyproject.toml $(VENV)/.torch-ready
	$(PIP) install -e ".[torch,plot,test]"
	touch $@

demo: $(VENV)/.demo-ready
	$(VENV)/bin/vatools demo

test: $(VENV)/.test-ready
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) vatools-demo .pytest_cache
