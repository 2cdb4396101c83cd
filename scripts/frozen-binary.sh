#!/usr/bin/env bash
# Build clmarl as it was at a commit, into a file of its own: the binary a batch of runs
# was frozen on, rebuilt on a new machine so that the batch's remaining runs run the code
# its first ones ran (each run's events.jsonl names the binary it ran).
#
#   scripts/frozen-binary.sh COMMIT OUT     e.g. scripts/frozen-binary.sh d2653b1 /tmp/clmarl-exp7
#
# Builds in a temporary git worktree, in a target dir of its own ($CLMARL_CACHE/target-frozen,
# first seeded with a copy of the clone's, timestamps kept, so the dependencies are not
# built again), with the LIBTORCH path the clone's .cargo/config.toml names, so
# libtorch's bindings are not rebuilt for the worktree's path. Not the clone's own target
# dir: cargo tells a path crate's sources from another commit's only by their
# timestamps, so a clone built after a worktree there would link the worktree's
# clmarl-core (and a worktree checked out before the clone's build, the clone's). Needs
# `make build` (or scripts/setup.sh) to have run once in this clone.
set -euo pipefail

if [ $# -ne 2 ]; then
  echo "usage: $0 COMMIT OUT (e.g. $0 d2653b1 /tmp/clmarl-exp7)" >&2
  exit 2
fi
commit=$1
out=$2
root="$(cd "$(dirname "$0")/.." && pwd)"
git -C "$root" rev-parse --verify --quiet "$commit^{commit}" >/dev/null ||
  { echo "$0: '$commit' is not a commit of $root" >&2; exit 2; }
libtorch="$root/.venv/lib/python3.11/site-packages/torch"
[ -f "$libtorch/lib/libtorch_cpu.so" ] ||
  { echo "$0: no libtorch at $libtorch: run 'make build' (or scripts/setup.sh) first" >&2; exit 2; }

cache="${CLMARL_CACHE:-$HOME/.cache/clmarl}"
export CARGO_TARGET_DIR="$cache/target-frozen"
if [ ! -d "$CARGO_TARGET_DIR/release" ] && [ -d "$cache/target/release" ]; then
  mkdir -p "$CARGO_TARGET_DIR"
  cp -a "$cache/target/release" "$CARGO_TARGET_DIR/"
fi
wt="$(mktemp -d /tmp/clmarl-frozen.XXXXXX)"
trap 'git -C "$root" worktree remove --force "$wt" >/dev/null 2>&1 || true; rm -rf "$wt"' EXIT
git -C "$root" worktree add --detach --quiet "$wt" "$commit"
export LIBTORCH="$libtorch"
# The project's own crates always from the worktree's sources, whatever artifacts of
# them (another commit's, the seed's) the target dir holds.
(cd "$wt" && cargo clean --release -p clmarl -p clmarl-core -p clmarl-control >/dev/null 2>&1 || true)
(cd "$wt" && cargo build --release --locked --bin clmarl)
cp "$CARGO_TARGET_DIR/release/clmarl" "$out"
echo "$out: clmarl at $(git -C "$root" rev-parse --short "$commit")"
