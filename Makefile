# Every target runs on .venv in the repo root, created on first use.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
export MUJOCO_GL ?= disable

.PHONY: setup test demo lint format clean

setup: $(STAMP)

# torch==2.13.0 first: it is the CPU build on this machine's disk; an unpinned
# torch would pull a multi-GB CUDA build. constraints.txt pins every other package to the
# versions docs/RESULTS.md was measured with.
$(STAMP): pyproject.toml constraints.txt
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet torch==2.13.0
	$(VPY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VPY) -m pytest -q

# The main job on the embedded default: learn grasp-force control from scratch in simulation
# (0.9 kg cuboid, Z-lift, tactile energy + Fourier model + pMPC), 10 trials in 1-3 minutes.
demo: setup
	$(VENV)/bin/torchrl-energy train run_name=demo loop.trials=10 loop.success_trials=0

lint: setup
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

clean:
	rm -rf $(VENV) runs
