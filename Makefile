# graspd: `make demo` and `make test` set everything up on a fresh Debian machine.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.graspd-installed
DEMO_OUT ?= demo_out

.PHONY: setup demo test lint bench clean

$(STAMP): pyproject.toml constraints.txt tools/system-deps.sh
	bash tools/system-deps.sh
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# constraints.txt pins torch to the CPU wheel (pyproject keeps torch>=2.3 for users) and fpsample.
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# The main job: grasp-server on the shipped models, a rendered pybullet pile, grasps through
# the SDK, demo_out/grasps.png + grasps.json, the best feasible grasp executed by a Panda
# hand (demo_out/before.png, after.png, grasp.gif), the server stopped.
demo: setup
	$(PY) -m graspd.sim_client.demo --out $(DEMO_OUT)

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest

lint: setup
	$(PY) -m ruff check .

bench: setup
	$(PY) bench/bench_grasp_nms.py
	$(PY) bench/bench_annotation.py
	$(PY) bench/bench_sparse_conv.py
	$(PY) bench/bench_detector.py --checkpoint models/checkpoints/erf-cpu.pt
	$(PY) bench/bench_grpc.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache .ruff_cache
