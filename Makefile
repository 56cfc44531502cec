# Everything a fresh clone needs: `make test` and `make demo` create .venv themselves.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv test test-fast lint demo bench bench-throughput bench-gpu clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	# torch first and pinned: a bare requirement can pull a multi-GB CUDA build.
	$(PY) -m pip install torch==2.13.0
	$(PY) -m pip install -e ".[test,sweep,bench]"
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	MUJOCO_GL=egl $(PY) -m pytest -q
	$(VENV)/bin/ruff check .

test-fast: $(STAMP)
	MUJOCO_GL=egl $(PY) -m pytest -q -m "not slow"

# The README's main job: SAC vs SAC+LEAST on the dead-end PointMaze, a plot and a one-line summary.
demo: $(STAMP)
	MUJOCO_GL=egl $(PY) recipes/demo.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(PY) benchmarks/least_overhead.py

# Ours (LEAST off / on) beside Stable-Baselines3, which the script installs in .venv-sb3 on first use.
bench-throughput: $(STAMP)
	MUJOCO_GL=egl $(PY) benchmarks/throughput.py

# For whoever has a GPU: the update, TD3/SAC+LEAST with the env on the CPU, DrQ-v2+LEAST (benchmarks/README.md).
bench-gpu: $(STAMP)
	MUJOCO_GL=egl $(PY) benchmarks/update_device_check.py --device cuda
	MUJOCO_GL=egl $(PY) benchmarks/drq_device_check.py --device cuda

clean:
	rm -rf $(VENV) .venv-sb3
