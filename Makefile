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
	# constraints.txt pins torch to the CPU wheel (pyproject keeps torch>=2.3 for users).
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# Until the detector lands, the demo is the grasp annotator on a mesh that ships with
# pybullet_data: labels, timing, and a picture of the best grasps.
demo: setup
	$(PY) -m graspd.training.annotate_cli "$$($(PY) -c 'import pybullet_data; print(pybullet_data.getDataPath())')/objects/mug.urdf" \
		--out $(DEMO_OUT) --points 500 --render
	@echo "demo: labels in $(DEMO_OUT)/mug.npz, best grasps drawn in $(DEMO_OUT)/mug.png"

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest

lint: setup
	$(PY) -m ruff check .

bench: setup
	$(PY) bench/bench_grasp_nms.py
	$(PY) bench/bench_annotation.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache .ruff_cache
