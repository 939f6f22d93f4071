# `make demo` and `make test` set everything up in .venv on a fresh machine, then run.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: install demo test test-durations coverage test-all test-slow bench clean lerobot-env test-lerobot

# torch goes in first, pinned to the CPU wheel a CPU machine carries (unpinned, pip would
# fetch a multi-GB CUDA build); a torch already in .venv (e.g. a CUDA build) is kept.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@# robosuite's controller kernels are numba functions cached in the venv: compiled on a fresh
	@# venv's first control step (~15-20 s on 2 cores), then loaded. Compiled here, once, as pip
	@# compiles .pyc, instead of in each of the first processes that step a simulator.
	MUJOCO_GL=egl $(BIN)/python -c "from anyview.sim.env import FreeViewEnv; e = FreeViewEnv('lift_cube', images=False); o, _ = e.reset(0); e.step(e.expert.act(o)); e.close()"
	touch $(STAMP)

install: $(STAMP)

# The main job at laptop scale (about 18 min on 2 cores): viewpoints gallery, then the problem and
# the answer side by side: DP from one fixed camera and pm_dp from random cameras, evaluated on the
# same unseen cameras -> outputs/demo/report.md and story.png. Rerunning resumes what is done.
demo: $(STAMP)
	$(BIN)/anyview gallery --task all --image-size 96 --out outputs/demo/viewpoints.png
	@echo "wrote outputs/demo/viewpoints.png: each task from 4 random free-view cameras, base-frame axes drawn through each calibration"
	$(BIN)/anyview demo --out outputs/demo

# One pytest worker per core (TEST_WORKERS=1 for one process); --dist loadfile keeps each test
# file in one worker, so its module fixtures (tiny stores, trained runs) are built once.
TEST_WORKERS ?= auto
# --no-loadscope-reorder: keep conftest.py's order (longest files first) instead of xdist's (most tests first).
XDIST := -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

# --durations=15: every run ends with its 15 slowest tests, so a test that grows is seen where it grows.
test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" $(XDIST) --durations=15

# Rewrites tests/durations.json (seconds per test file), by which conftest.py starts the longest
# files first; rerun it when files grow or move.
test-durations: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" $(XDIST) --record-durations tests/durations.json

# The line coverage of src/anyview over what CI runs, `make test` and `make test-slow` (terminal
# summary, and coverage.json); COVER_MARK="not slow" for `make test`'s alone.
COVER_MARK ?=
coverage: $(STAMP)
	$(BIN)/python -m pytest -q $(if $(COVER_MARK),-m "$(COVER_MARK)") $(XDIST) --cov=anyview --cov-report=term --cov-report=json:coverage.json

test-all: $(STAMP)
	$(BIN)/python -m pytest -q $(XDIST)

# Only the `slow` tests (the long end-to-end runs: a killed generation, torchrun, the tiny demo,
# the lifted Cal. DP's two stages); CI runs them after `make test`.
test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow $(XDIST) --durations=15

# LeRobot 0.4.4, the newest release for Python 3.11, in a venv of its own: its pins (torch<2.11,
# torchvision<0.26) clash with ours. Only the `lerobot` tests use it (tests/test_lerobot.py: an
# export loaded by LeRobotDataset itself). PyPI's torch 2.10 is a CUDA build (~8 GB with its
# libraries) that also runs on a CPU; LEROBOT_TORCH_INDEX=<a CPU wheel index> brings the small
# CPU build instead. torchcodec, LeRobot's default video decoder, loads FFmpeg's shared
# libraries (Debian: apt-get install ffmpeg); without them the test decodes with its pyav backend.
LEROBOT_VENV := .venv-lerobot
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed-stamp
LEROBOT_TORCH_INDEX ?=

$(LEROBOT_STAMP):
	$(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(if $(LEROBOT_TORCH_INDEX),$(LEROBOT_VENV)/bin/python -m pip install --quiet --index-url $(LEROBOT_TORCH_INDEX) torch==2.10.0 torchvision==0.25.0)
	$(LEROBOT_VENV)/bin/python -m pip install --quiet lerobot==0.4.4
	touch $(LEROBOT_STAMP)

# Then anyview and its LeRobot env plug-in (integrations/lerobot_env_anyview: `lerobot-eval
# --env.type=anyview`, tests/test_lerobot_env.py), both editable, on LeRobot's own torch, NumPy 2
# and pyarrow 26: anyview goes in --no-deps, after its dependencies as pyproject.toml lists them
# (read at build time, so the list cannot drift) less three: torch (LeRobot's; its pin is
# LeRobot's to make), pyarrow (anyview's <26 only guards NumPy 1) and robosuite, which goes in
# --no-deps with the two of its dependencies LeRobot lacks (numba, scipy): it pins numpy<2
# through mink 0.0.5, and pip would meet that by downgrading LeRobot's NumPy. anyview never
# imports mink (nor qpsolvers, pytest, opencv-python: LeRobot's opencv-python-headless serves),
# and its episodes come out bit for bit the same on NumPy 2.2 as on 1.26.
LEROBOT_ANYVIEW_STAMP := $(LEROBOT_VENV)/.anyview-stamp
LEROBOT_ANYVIEW_REQS := $(LEROBOT_VENV)/anyview-requirements.txt
$(LEROBOT_ANYVIEW_STAMP): $(LEROBOT_STAMP) pyproject.toml integrations/lerobot_env_anyview/pyproject.toml
	$(LEROBOT_VENV)/bin/python -c "import tomllib; deps = tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']; print('\n'.join(d for d in deps if not d.startswith(('torch', 'pyarrow', 'robosuite'))))" > $(LEROBOT_ANYVIEW_REQS)
	$(LEROBOT_VENV)/bin/python -m pip install --quiet -r $(LEROBOT_ANYVIEW_REQS) 'numba>=0.49.1' 'scipy>=1.2.3'
	$(LEROBOT_VENV)/bin/python -m pip install --quiet --no-deps robosuite==1.5.2
	$(LEROBOT_VENV)/bin/python -m pip install --quiet --no-deps -e .
	$(LEROBOT_VENV)/bin/python -m pip install --quiet -e integrations/lerobot_env_anyview
	$(LEROBOT_VENV)/bin/python -c "import lerobot_env_anyview, robosuite, mujoco, numpy; print('lerobot_env_anyview: ok, numpy', numpy.__version__)"
	touch $(LEROBOT_ANYVIEW_STAMP)

lerobot-env: $(LEROBOT_ANYVIEW_STAMP)

test-lerobot: $(STAMP) $(LEROBOT_ANYVIEW_STAMP)
	$(BIN)/python -m pytest -q -m lerobot tests/test_lerobot.py tests/test_lerobot_env.py

bench: $(STAMP)
	$(BIN)/python benchmarks/sim_speed.py --out outputs/bench/sim_speed.json

clean:
	rm -rf $(VENV) outputs .pytest_cache
