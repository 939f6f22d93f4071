# `make demo` and `make test` set everything up in .venv on a fresh machine, then run.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: install demo test test-all bench clean

# torch goes in first, pinned to the CPU wheel a CPU machine carries (unpinned, pip would
# fetch a multi-GB CUDA build); a torch already in .venv (e.g. a CUDA build) is kept.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The main job at laptop scale (about 15-20 min on 2 cores): viewpoints gallery, then generate ->
# train DP from the fixed camera -> evaluate there and from free views -> outputs/demo/report.md. Rerunning resumes what is done.
demo: $(STAMP)
	$(BIN)/anyview gallery --task all --image-size 96 --out outputs/demo/viewpoints.png
	@echo "wrote outputs/demo/viewpoints.png: each task from 4 random free-view cameras, base-frame axes drawn through each calibration"
	$(BIN)/anyview demo --out outputs/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/sim_speed.py --out outputs/bench/sim_speed.json

clean:
	rm -rf $(VENV) outputs .pytest_cache
