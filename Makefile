# vpc-stacking: `make test` and `make demo` build .venv from nothing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: test test-slow demo bench bench-model clean install

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/pytest -q

test-slow: $(STAMP)
	$(BIN)/pytest -q -m slow

demo: $(STAMP)
	$(BIN)/vpc-stack demo

# The maintained benchmarks (bench/), each <= 10 min on 2 CPU cores. `bench` needs nothing but the
# install; `bench-model` needs the three splits of the README's quick start in data/ and measures
# the shipped model (runs/shipped). One-off experiments live in experiments/ (its README).
bench: $(STAMP)
	$(BIN)/python bench/results.py --check
	$(BIN)/python bench/collect.py
	$(BIN)/python bench/kinematics.py
	$(BIN)/python bench/train_throughput.py
	$(BIN)/python bench/plan_latency.py
	$(BIN)/python bench/expert_replay.py
	$(BIN)/python bench/grounding_robustness.py --scenes 30 --levels 4
	$(BIN)/python bench/grounding_timing.py

bench-model: $(STAMP)
	$(BIN)/python bench/inference_gain.py runs/shipped --data data/val.h5 --episodes 45
	$(BIN)/python bench/planning_loss.py runs/shipped --data data/val.h5 --episodes 30
	$(BIN)/python bench/mental_colours.py runs/shipped --data data/test.h5 --episodes 45
	$(BIN)/python bench/plan_precision.py runs/shipped --data data/val.h5 --episodes 12
	$(BIN)/python bench/role_swap.py runs/shipped --data data/test.h5
	$(BIN)/python bench/baselines.py --train data/train.h5 --data data/test.h5 --episodes 24
	$(BIN)/python bench/attention.py runs/shipped --data data/val.h5 --episodes 20

clean:
	rm -rf $(VENV) out
