#!/usr/bin/env python3
"""Statistics of SMACv2's own team and start-position generators, for the arena's test.

Runs SMACv2's `distributions.py` (oxwhirl/smacv2, smacv2/env/starcraft2/) many times per
scenario with a seeded generator and writes what a test can compare a sampler against:
the unit types' frequencies, how often a team is all exception types, the start modes'
frequency, where allies and enemies start (means, spreads, distance from the centre,
quadrants) and how often consecutive enemies start in the same quadrant (SMACv2 fills its
groups with consecutive enemies, in multinomial sizes).

Usage: SMACV2_SRC=/path/to/smacv2 python3 scripts/smacv2-distributions.py OUT.json [DRAWS]
Needs numpy only.
"""

import importlib.util
import json
import os
import sys

import numpy as np

SRC = os.environ.get("SMACV2_SRC")
if not SRC:
    sys.exit("set SMACV2_SRC to a checkout of github.com/oxwhirl/smacv2")
spec = importlib.util.spec_from_file_location(
    "distributions", os.path.join(SRC, "smacv2/env/starcraft2/distributions.py"))
dist = importlib.util.module_from_spec(spec)
spec.loader.exec_module(dist)

SEED = 20261224
POOLS = {
    "terran": (["marine", "marauder", "medivac"], [0.45, 0.45, 0.1], ["medivac"]),
    "protoss": (["stalker", "zealot", "colossus"], [0.45, 0.45, 0.1], []),
    "zerg": (["zergling", "baneling", "hydralisk"], [0.45, 0.1, 0.45], ["baneling"]),
}
SCENARIOS = [("terran", 5, 5), ("protoss", 10, 11), ("zerg", 20, 23), ("terran", 10, 11)]


def seeded(module):
    """SMACv2's generators draw from `default_rng()` and `random.shuffle`: seed both."""
    rng = np.random.default_rng(SEED)
    module.default_rng = lambda: rng
    import random
    random.seed(SEED)
    return rng


def quadrant(x, y):
    return int(x >= 16) * 2 + int(y >= 16)


def stats(race, n, m, draws):
    kinds, weights, exceptions = POOLS[race]
    team_cfg = {"unit_types": kinds, "weights": weights, "exception_unit_types": exceptions,
                "n_units": n, "n_enemies": m, "env_key": "team_gen", "observe": True}
    teams = dist.WeightedTeamsDistribution(team_cfg)
    pos_cfg = {"n_units": n, "n_enemies": m, "map_x": 32, "map_y": 32, "p": 0.5,
               "env_key": "start_positions"}
    starts = dist.SurroundedAndReflectPositionDistribution(pos_cfg)
    ally_counts = {k: 0 for k in kinds}
    extra_counts = {k: 0 for k in kinds}
    all_exception = 0
    surrounded = 0
    sur_dist, ref_ax, ref_ay, ref_ex = [], [], [], []
    same_quadrant, pairs, quadrants = 0, 0, [0, 0, 0, 0]
    for _ in range(draws):
        t = teams.generate()["team_gen"]
        for k in t["ally_team"]:
            ally_counts[k] += 1
        for k in t["enemy_team"][n:]:
            extra_counts[k] += 1
        all_exception += all(k in exceptions for k in t["ally_team"])
        s = starts.generate()
        ally = s["ally_start_positions"]["item"]
        enemy = s["enemy_start_positions"]["item"]
        if np.allclose(ally, ally[0]):
            surrounded += 1
            d = np.hypot(enemy[:, 0] - 16, enemy[:, 1] - 16)
            sur_dist.extend(d.tolist())
            q = [quadrant(x, y) for x, y in enemy]
            for a in q:
                quadrants[a] += 1
            same_quadrant += sum(q[i] == q[i + 1] for i in range(m - 1))
            pairs += m - 1
        else:
            ref_ax.extend(ally[:, 0].tolist())
            ref_ay.extend(ally[:, 1].tolist())
            ref_ex.extend(enemy[:, 0].tolist())
    total_allies = draws * n
    extras = max(1, draws * (m - n))
    return {
        "race": race, "n_agents": n, "n_enemies": m, "draws": draws,
        "ally_type_freq": {k: v / total_allies for k, v in ally_counts.items()},
        "extra_enemy_type_freq": {k: v / extras for k, v in extra_counts.items()} if m > n else None,
        "all_exception_teams": all_exception / draws,
        "surrounded_freq": surrounded / draws,
        "surrounded_enemy_centre_distance_mean": float(np.mean(sur_dist)),
        "surrounded_enemy_centre_distance_std": float(np.std(sur_dist)),
        "surrounded_enemy_quadrant_freq": [q / sum(quadrants) for q in quadrants],
        "surrounded_consecutive_same_quadrant": same_quadrant / pairs,
        "reflect_ally_x_mean": float(np.mean(ref_ax)), "reflect_ally_x_std": float(np.std(ref_ax)),
        "reflect_ally_y_mean": float(np.mean(ref_ay)), "reflect_ally_y_std": float(np.std(ref_ay)),
        "reflect_enemy_x_mean": float(np.mean(ref_ex)),
    }


def main():
    out = sys.argv[1]
    draws = int(sys.argv[2]) if len(sys.argv) > 2 else 20000
    seeded(dist)
    result = {
        "source": "SMACv2's distributions.py (github.com/oxwhirl/smacv2 @ "
                  + os.environ.get("SMACV2_COMMIT", "unknown")
                  + ") via scripts/smacv2-distributions.py, weighted_teams and "
                  "surrounded_and_reflect (p 0.5) on 32x32, seeded",
        "scenarios": {f"{r}_{n}_vs_{m}": stats(r, n, m, draws) for r, n, m in SCENARIOS},
    }
    with open(out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
