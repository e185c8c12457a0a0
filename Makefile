# vpc-stacking: `make test` and `make demo` build .venv from nothing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: test test-slow demo bench clean install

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

bench: $(STAMP)
	$(BIN)/python bench/collect.py
	$(BIN)/python bench/kinematics.py
	$(BIN)/python bench/train_throughput.py
	$(BIN)/python bench/plan_latency.py

clean:
	rm -rf $(VENV) out
