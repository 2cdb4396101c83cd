#!/usr/bin/env python3
"""SMACv2's own QMIX training curves, per run, as plain JSON for the arena's fidelity table.

Reads smacv2/examples/results/smac2_training_results.pkl from a SMACv2 checkout (the
pickle needs pandas < 2 and numpy < 2 to load) and writes every QMIX run's test win
rate curve per scenario, and each run's reading at 1M and 2M env steps (the mean of its
test evaluations in the 100k env steps up to the budget), to
results/published/smacv2_qmix.json.

    SMACV2_SRC=/path/to/smacv2 python scripts/smacv2-published.py
"""
import json
import os
import pickle
import statistics
import sys

src = os.environ.get("SMACV2_SRC")
if not src:
    sys.exit("set SMACV2_SRC to a SMACv2 checkout (github.com/oxwhirl/smacv2)")
path = os.path.join(src, "smacv2/examples/results/smac2_training_results.pkl")
with open(path, "rb") as f:
    data = pickle.load(f)


def reading(steps, wins, budget, window=100_000):
    inside = [w for s, w in zip(steps, wins) if budget - window < s <= budget]
    return round(statistics.fmean(inside), 4) if inside else None


out = {
    "source": "oxwhirl/smacv2, smacv2/examples/results/smac2_training_results.pkl",
    "reading": "a run's mean test win rate over its evaluations in the 100k env steps up to the budget",
    "scenarios": {},
}
for scenario, algos in sorted(data.items()):
    runs = []
    for frame in algos["QMIX"]:
        steps = [int(s) for s in frame["step"]]
        wins = [round(float(w), 5) for w in frame["mean_test_win_rate"]]
        runs.append(
            {
                "at_1m": reading(steps, wins, 1_000_000),
                "at_2m": reading(steps, wins, 2_000_000),
                "steps": steps,
                "test_win_rate": wins,
            }
        )
    out["scenarios"][scenario] = {"qmix_runs": runs}
dest = os.path.join(os.path.dirname(__file__), "..", "results", "published", "smacv2_qmix.json")
with open(dest, "w") as f:
    json.dump(out, f, separators=(",", ":"))
    f.write("\n")
for scenario, v in out["scenarios"].items():
    one = [r["at_1m"] for r in v["qmix_runs"]]
    two = [r["at_2m"] for r in v["qmix_runs"]]
    print(f"{scenario}: {len(one)} runs, at 1M {one}, at 2M {two}")
