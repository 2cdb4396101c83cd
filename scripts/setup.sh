#!/usr/bin/env bash
# One-time, idempotent set-up for clmarl on a fresh Debian machine.
#
# Why a script: tch needs libtorch 2.13.0, which only ships (for Linux) inside the
# CUDA torch wheel; rerun's native viewer ships inside the rerun-sdk wheel. Both go
# into a venv kept in a cache *outside* the clone, so fresh CI clones reuse it.
# A second run does no network work: every step checks before it acts.
set -euo pipefail

CACHE="${CLMARL_CACHE:-$HOME/.cache/clmarl}"
VENV="$CACHE/venv"
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
TORCH_VERSION=2.13.0
RERUN_VERSION=0.36.3

mkdir -p "$CACHE/target"

# Debian packages: pkg-config for the build; Mesa's Vulkan drivers, through which the
# Rerun viewer draws on the CPU where there is no GPU (software OpenGL cannot draw it);
# Chromium, the headless browser that tests `--serve-web`'s web viewer.
need_apt=()
for pkg in pkg-config mesa-vulkan-drivers chromium; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${need_apt[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating venv at $VENV"
  python3 -m venv "$VENV"
fi
TORCH_LIB="$VENV/lib/python3.11/site-packages/torch/lib"
if [ ! -f "$TORCH_LIB/libtorch_cpu.so" ]; then
  echo "setup: installing libtorch $TORCH_VERSION (torch wheel, no deps)"
  "$VENV/bin/pip" install -q --no-deps "torch==$TORCH_VERSION" \
    nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85
fi
# A GPU machine (an NVIDIA GPU that nvidia-smi lists, or CLMARL_CUDA=1; CLMARL_CUDA=0
# skips it): the CUDA libraries libtorch_cuda.so needs, i.e. the nvidia-* wheels the
# torch wheel depends on (a few GB), for `clmarl train --device cuda`.
want_cuda=${CLMARL_CUDA:-auto}
if [ "$want_cuda" = auto ]; then
  want_cuda=0
  if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L 2>/dev/null | grep -q GPU; then want_cuda=1; fi
fi
if [ "$want_cuda" = 1 ] && ! "$VENV/bin/python" -c "import ctypes; ctypes.CDLL('$TORCH_LIB/libtorch_cuda.so')" 2>/dev/null; then
  echo "setup: installing the CUDA libraries of torch $TORCH_VERSION (for --device cuda)"
  "$VENV/bin/pip" install -q "torch==$TORCH_VERSION"
fi
if [ ! -x "$VENV/bin/rerun" ]; then
  echo "setup: installing the Rerun viewer (rerun-sdk==$RERUN_VERSION)"
  "$VENV/bin/pip" install -q "rerun-sdk==$RERUN_VERSION"
fi

# playwright-core drives Debian's Chromium in the web viewer test (tests/web_viewer.rs);
# it never downloads a browser of its own.
PLAYWRIGHT_VERSION=1.64.1
if command -v npm >/dev/null 2>&1 && [ ! -f "$CACHE/node/node_modules/playwright-core/package.json" ]; then
  echo "setup: installing playwright-core $PLAYWRIGHT_VERSION (drives Debian's Chromium in a test)"
  mkdir -p "$CACHE/node"
  npm install -s --prefix "$CACHE/node" --no-audit --no-fund "playwright-core@$PLAYWRIGHT_VERSION" >/dev/null
fi

# The Python package's build and test tools (python/: `make test` builds it with maturin
# and runs its pytest suite), in a venv of their own beside libtorch's.
PYVENV="$CACHE/pyvenv"
if [ ! -x "$PYVENV/bin/maturin" ] || [ ! -d "$PYVENV/lib/python3.11/site-packages/pettingzoo" ] \
  || [ ! -x "$PYVENV/bin/rerun" ]; then
  echo "setup: creating the Python package's venv at $PYVENV (maturin, numpy, pytest, pettingzoo, rerun-sdk)"
  [ -x "$PYVENV/bin/python" ] || python3 -m venv "$PYVENV"
  "$PYVENV/bin/pip" install -q "maturin==1.16.0" "numpy==2.4.6" "pytest==9.2.0" \
    "pettingzoo==1.28.0" "gymnasium==1.4.0" "rerun-sdk==$RERUN_VERSION"
fi

# Links from the clone into the cache, so plain `cargo build` / `cargo test` work too:
# .cargo/config.toml points LIBTORCH at .venv, and target/ is the cached target dir.
ln -sfn "$VENV" "$ROOT/.venv"
if [ ! -L "$ROOT/target" ]; then
  [ -e "$ROOT/target" ] && rm -rf "$ROOT/target"
  ln -s "$CACHE/target" "$ROOT/target"
fi
echo "setup: ok (cache $CACHE)"
