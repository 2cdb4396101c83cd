# The two commands of the README: `make run` (the main job) and `make test` (the suite).
# Both do all set-up on a fresh machine (scripts/setup.sh, idempotent) and keep cargo's
# target dir and the libtorch venv in $(CLMARL_CACHE), outside the clone.
SHELL := /bin/bash
export CLMARL_CACHE ?= $(HOME)/.cache/clmarl
export CARGO_TARGET_DIR := $(CLMARL_CACHE)/target
BIN := $(CARGO_TARGET_DIR)/release/clmarl
# Arguments for `make run`, e.g. make run ARGS="--map 8m --steps 200000"
ARGS ?=
# Where `make run` trains: cpu, or cuda on a GPU machine (setup installs the CUDA
# libraries there; docs/training.md, "On a GPU").
DEVICE ?= cpu

# The Python package (python/): built into its own venv with its own target dir, so
# that it never waits on the main crate's build.
PYVENV := $(CLMARL_CACHE)/pyvenv
PYENV := VIRTUAL_ENV=$(PYVENV) PATH=$(PYVENV)/bin:$$PATH CARGO_TARGET_DIR=$(CLMARL_CACHE)/py-target

.PHONY: setup build run test bench python
setup:
	@bash scripts/setup.sh

build: setup
	cargo build --release --locked

run: build
	$(BIN) train --map 3m --method cl-marl --demo --device $(DEVICE) $(ARGS)

test: setup
	cargo fmt --all --check
	cargo clippy --release --locked --workspace --all-targets -- -D warnings
	cargo test --release --locked --workspace
	cargo fmt --manifest-path python/Cargo.toml --check
	$(PYENV) cargo clippy --release --locked --manifest-path python/Cargo.toml -- -D warnings
	$(MAKE) python
	$(PYVENV)/bin/python -m pytest -q python/tests

# Build and install the Python package into the package venv (`pip install ./python`
# does the same into any venv).
python: setup
	cd python && $(PYENV) maturin develop --release --locked -q

bench: build
	$(BIN) bench arena
