# The two commands of the README: `make run` (the main job) and `make test` (the suite).
# Both do all set-up on a fresh machine (scripts/setup.sh, idempotent) and keep cargo's
# target dir and the libtorch venv in $(CLMARL_CACHE), outside the clone.
SHELL := /bin/bash
export CLMARL_CACHE ?= $(HOME)/.cache/clmarl
export CARGO_TARGET_DIR := $(CLMARL_CACHE)/target
BIN := $(CARGO_TARGET_DIR)/release/clmarl
# Arguments for `make run`, e.g. make run ARGS="--map 8m --steps 200000"
ARGS ?=

.PHONY: setup build run test bench
setup:
	@bash scripts/setup.sh

build: setup
	cargo build --release --locked

run: build
	$(BIN) train --map 3m --method cl-marl --demo $(ARGS)

test: setup
	cargo fmt --check
	cargo clippy --release --locked --all-targets -- -D warnings
	cargo test --release --locked

bench: build
	$(BIN) bench arena
