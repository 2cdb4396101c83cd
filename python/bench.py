"""Env steps per second from Python, as a SMAC training loop sees them: get_obs,
get_state and get_avail_actions every step, random available actions drawn in numpy.

    python python/bench.py [--seconds 3] [--maps 3m,27m_vs_30m]

Prints per map: steps/s, and the share of the time spent inside the arena's step (the
rest is the Python side: the calls, the arrays, numpy's draws); then the same loop on a
VecEnv of --vec arenas, stepped in one call."""

import argparse
import platform
import time

import numpy as np

from clmarl import StarCraft2Env, VecEnv


def cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def run(map_name: str, seconds: float):
    env = StarCraft2Env(map_name=map_name, seed=1)
    rng = np.random.default_rng(1)
    steps = 0
    in_step = 0.0
    env.reset()
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.get_obs_array()
        env.get_state()
        avail = env.get_avail_actions_array()
        # One uniform draw per agent among its available actions.
        p = avail / avail.sum(axis=1, keepdims=True)
        actions = (p.cumsum(axis=1) > rng.random((len(p), 1))).argmax(axis=1)
        t0 = time.perf_counter()
        _, terminated, _ = env.step(actions.tolist())
        in_step += time.perf_counter() - t0
        steps += 1
        if terminated:
            env.reset()
    wall = time.perf_counter() - start
    return steps / wall, in_step / wall


def run_vec(map_name: str, num_envs: int, seconds: float):
    env = VecEnv(map_name=map_name, num_envs=num_envs, seed=1)
    rng = np.random.default_rng(1)
    steps = 0
    in_step = 0.0
    env.reset()
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.get_obs()
        env.get_state()
        avail = env.get_avail_actions()
        p = avail / avail.sum(axis=2, keepdims=True)
        actions = (p.cumsum(axis=2) > rng.random(p.shape[:2] + (1,))).argmax(axis=2)
        t0 = time.perf_counter()
        env.step(actions)
        in_step += time.perf_counter() - t0
        steps += num_envs
    wall = time.perf_counter() - start
    return steps / wall, in_step / wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--maps", default="3m,27m_vs_30m")
    ap.add_argument("--vec", type=int, default=16, help="arenas per VecEnv call (0: skip)")
    args = ap.parse_args()
    print(f"clmarl from Python on {cpu_model()}, one core, {args.seconds:.0f} s per map")
    for m in args.maps.split(","):
        sps, share = run(m, args.seconds)
        print(f"{m:>12}: {sps:10.0f} env steps/s  ({100 * share:.0f}% of the time in the arena's step)")
        if args.vec:
            sps, share = run_vec(m, args.vec, args.seconds)
            print(f"{'':>12}  {sps:10.0f} env steps/s with VecEnv(num_envs={args.vec})"
                  f"  ({100 * share:.0f}% in the arenas' steps)")


if __name__ == "__main__":
    main()
