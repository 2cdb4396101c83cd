#!/usr/bin/env python3
"""The fidelity table's readings (docs/arena.md, "Difficulty fidelity") from run
directories: per run, the mean test win rate of the evaluations in the last 100k env
steps up to a budget (SMACv2's published reading, results/published/smacv2_qmix.json),
and the maximum test win rate up to it (the SMAC paper's Table 2 reads the maximum of
the median curve).

    scripts/fidelity-readings.py results/runs/fidelity-smacv2-5v5-protocol --budget 1000000
    scripts/fidelity-readings.py results/runs/fidelity-smac-5m_vs_6m --budget 2000000

Each run's line also gives the env steps of its first evaluation at or above each of
`--reach` (0.8 and 0.9 unless told), as the table's prose quotes them ("first reaches 0.8
at 341k"), or "never" up to the budget.

With several seeds of one setting (run directories that differ only in their last
component, `seedN`), it also prints the maximum over training of their median curve, the
SMAC paper's Table 2 reading: the median across seeds of each evaluation (the k-th of
every run), then its maximum up to the budget.
"""

import argparse
import json
import pathlib
import statistics


def readings(metrics: pathlib.Path, budget: int):
    rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    upto = [r for r in rows if r["env_steps"] <= budget + 100]
    window = [r["test_win_rate"] for r in upto if r["env_steps"] >= budget - 100_000]
    if not upto or rows[-1]["env_steps"] < budget:
        return None
    return sum(window) / len(window), max(r["test_win_rate"] for r in upto), len(window)


def first_reach(metrics: pathlib.Path, budget: int, threshold: float):
    """Env steps of the first evaluation at or above `threshold` up to the budget, or None."""
    rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    for r in rows:
        if r["env_steps"] > budget + 100:
            break
        if r.get("test_win_rate") is not None and r["test_win_rate"] >= threshold:
            return r["env_steps"]
    return None


def median_curve_max(runs, budget: int):
    """The maximum of the seeds' median test win rate per evaluation, up to the budget."""
    curves = []
    for m in runs:
        rows = [json.loads(line) for line in m.read_text().splitlines() if line.strip()]
        curves.append([r["test_win_rate"] for r in rows
                       if r.get("test_win_rate") is not None and r["env_steps"] <= budget + 100])
    n = min(len(c) for c in curves)
    return max(statistics.median(c[k] for c in curves) for k in range(n))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=pathlib.Path)
    ap.add_argument("--budget", type=int, required=True)
    ap.add_argument("--reach", type=lambda v: [float(x) for x in v.split(",")], default=[0.8, 0.9],
                    help="win rates whose first crossing each run's line gives (comma-separated)")
    a = ap.parse_args()
    for m in sorted(a.root.rglob("metrics.jsonl")):
        if "checkpoints" in m.parts:
            continue
        run = m.parent.relative_to(a.root)
        r = readings(m, a.budget)
        if r is None:
            print(f"{run}: short of {a.budget} env steps")
        else:
            mean, best, n = r
            firsts = []
            for t in a.reach:
                at = first_reach(m, a.budget, t)
                firsts.append(f"first >= {t:g} {'never' if at is None else f'at {at}'}")
            print(f"{run}: mean {mean:.3f} over the last 100k ({n} evaluations), max {best:.3f}, "
                  + ", ".join(firsts))
    settings = {}
    for m in sorted(a.root.rglob("metrics.jsonl")):
        if "checkpoints" in m.parts or readings(m, a.budget) is None:
            continue
        settings.setdefault(m.parent.parent.relative_to(a.root), []).append(m)
    for setting, runs in sorted(settings.items()):
        if len(runs) > 1:
            print(f"{setting}: the maximum of the median curve of {len(runs)} seeds {median_curve_max(runs, a.budget):.3f}")


if __name__ == "__main__":
    main()
