#!/usr/bin/env python3
"""Ground truth from SMACv2's own featurisation code, without StarCraft II.

SMACv2's `StarCraft2Env` (oxwhirl/smacv2, smacv2/env/starcraft2/starcraft2.py) is imported
with stand-ins for pysc2, s2clientprotocol and absl (its featurisation touches none of
them), given synthetic units, and asked for `get_obs_agent` (in a chosen agent order,
as `get_obs` visits agents in a shuffled one), `get_state` and
`get_avail_agent_actions`. SMACv2's observation is stateful: an enemy is observed only
once some agent has spotted it (`enemy_tags`, `obs_enemies`), so each case gives that
state before and after.

Usage: SMACV2_SRC=/path/to/smacv2 python3 scripts/smacv2-vectors.py OUT.json
Needs numpy only. Writes tests/data/smacv2_featurisation.json's format (its README).
"""

import json
import os
import random
import sys
import types

import numpy as np

SRC = os.environ.get("SMACV2_SRC")
if not SRC or not os.path.isdir(os.path.join(SRC, "smacv2")):
    sys.exit("set SMACV2_SRC to a checkout of github.com/oxwhirl/smacv2")


class _Anything(types.ModuleType):
    """A module whose every attribute is another stand-in (constants, classes, calls)."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return _Anything(f"{self.__name__}.{name}")

    def __call__(self, *args, **kwargs):
        return _Anything(self.__name__ + "()")


class _Units:
    """pysc2.lib.units: the SC2 unit type ids SMACv2 compares against."""

    class Terran:
        Marine, Marauder, Medivac = 48, 51, 54

    class Protoss:
        Zealot, Stalker, Colossus = 73, 74, 4

    class Zerg:
        Baneling, Zergling, Hydralisk = 9, 105, 107

    class Neutral:
        pass


for name in ["absl", "absl.logging", "absl.flags", "pysc2", "pysc2.maps", "pysc2.run_configs",
             "pysc2.lib", "pysc2.lib.protocol", "s2clientprotocol",
             "s2clientprotocol.common_pb2", "s2clientprotocol.sc2api_pb2",
             "s2clientprotocol.raw_pb2", "s2clientprotocol.debug_pb2"]:
    sys.modules[name] = _Anything(name)
units_mod = types.ModuleType("pysc2.lib.units")
for cls in ("Terran", "Protoss", "Zerg", "Neutral"):
    setattr(units_mod, cls, getattr(_Units, cls))
sys.modules["pysc2.lib.units"] = units_mod
maps_lib = types.ModuleType("pysc2.maps.lib")
maps_lib.Map = type("Map", (), {})
sys.modules["pysc2.maps"].lib = maps_lib
sys.modules["pysc2.maps.lib"] = maps_lib
flags = types.ModuleType("absl.flags")
flags.FLAGS = lambda argv: None
sys.modules["absl.flags"] = flags
sys.modules["absl"].flags = flags
sys.path.insert(0, SRC)

from smacv2.env.starcraft2.starcraft2 import StarCraft2Env  # noqa: E402

# SC2's health and shields (SMACv2 reads them from the game; the arena's unit table).
STATS = {
    "marine": (45, 0), "marauder": (125, 0), "medivac": (150, 0),
    "stalker": (80, 80), "zealot": (100, 50), "colossus": (200, 150),
    "zergling": (35, 0), "baneling": (30, 0), "hydralisk": (90, 0),
}
SC2_TYPE = {
    "marine": 48, "marauder": 51, "medivac": 54, "zealot": 73, "stalker": 74,
    "colossus": 4, "baneling": 9, "zergling": 105, "hydralisk": 107,
}
# The order of SMACv2's RL unit ids on the 10gen maps (min_unit_type + k).
GEN_ORDER = ["baneling", "colossus", "hydralisk", "marauder", "marine", "medivac",
             "stalker", "zealot", "zergling"]
MIN_UNIT_TYPE = 1970
# Classic maps: the allies' ids from min_unit_type in SMAC's per-map-type order.
CLASSIC_ORDER = {
    "marines": ["marine"], "stalkers_and_zealots": ["stalker", "zealot"],
    "MMM": ["marauder", "marine", "medivac"],
}


class Pos:
    def __init__(self, x, y):
        self.x, self.y, self.z = x, y, 0.0


class Unit:
    def __init__(self, kind, x, y, health, shield, cooldown, energy, unit_type):
        self.kind = kind
        self.pos = Pos(x, y)
        self.health, self.health_max = health, STATS[kind][0]
        self.shield, self.shield_max = shield, STATS[kind][1]
        self.weapon_cooldown, self.energy = cooldown, energy
        self.unit_type = unit_type


class Data:
    units = [None] * (MIN_UNIT_TYPE + 9)


class Controller:
    def data(self):
        return Data()


def make_env(map_name, options, n_units=None, n_enemies=None, observe=True):
    kwargs = dict(options)
    mask_probability = kwargs.pop("mask_probability", None)
    if map_name.startswith("10gen_"):
        kwargs["capability_config"] = {
            "n_units": n_units, "n_enemies": n_enemies,
            "team_gen": {"n_units": n_units, "n_enemies": n_enemies, "observe": observe},
            "start_positions": {"n_enemies": n_enemies},
        }
    env = StarCraft2Env(map_name=map_name, **kwargs)
    env._controller = Controller()
    env.map_x = env.map_y = 32
    env.max_distance_x = env.max_distance_y = 32
    env.pathing_grid = np.ones((32, 32), dtype=bool)
    env.terrain_height = np.zeros((32, 32))
    env._init_ally_unit_types(MIN_UNIT_TYPE)
    env._mask_probability = mask_probability
    return env


def ally_type(env, kind):
    if env.map_name.startswith("10gen_"):
        return env._min_unit_type + GEN_ORDER.index(kind)
    return MIN_UNIT_TYPE + CLASSIC_ORDER.get(env.map_type, [kind]).index(kind)


def random_units(rng, kinds, ally, env, alive_p=0.85, spread=7.0):
    out = []
    for kind in kinds:
        health_max, shield_max = STATS[kind]
        alive = rng.random() < alive_p
        health = round(rng.uniform(1, health_max), 2) if alive else 0.0
        shield = round(rng.uniform(0, shield_max), 2) if alive and shield_max else 0.0
        cooldown = round(rng.uniform(0, 30), 2)
        energy = round(rng.uniform(0, 200), 2) if kind == "medivac" else 0.0
        x = round(min(max(16 + rng.gauss(0, spread), 0.3), 31.7), 3)
        y = round(min(max(16 + rng.gauss(0, spread), 0.3), 31.7), 3)
        t = ally_type(env, kind) if ally else SC2_TYPE[kind]
        out.append(Unit(kind, x, y, health, shield, cooldown, energy, t))
    return out


def unit_json(u):
    return {"kind": u.kind, "x": u.pos.x, "y": u.pos.y, "health": u.health,
            "shield": u.shield, "weapon_cooldown": u.weapon_cooldown, "energy": u.energy}


def rounded(v):
    return [round(float(x), 6) for x in v]


def run_case(env, rng, ally_kinds, enemy_kinds, spotted_before):
    env.agents = dict(enumerate(random_units(rng, ally_kinds, True, env)))
    env.enemies = dict(enumerate(random_units(rng, enemy_kinds, False, env)))
    env._episode_steps = rng.randrange(0, env.episode_limit)
    last = [rng.randrange(env.n_actions) for _ in range(env.n_agents)]
    env.last_action = np.eye(env.n_actions)[np.array(last)]
    env.obs_enemies = np.zeros((env.n_enemies, env.n_agents))
    env.enemy_tags = [None] * env.n_enemies
    if spotted_before:
        for e in range(env.n_enemies):
            if rng.random() < 0.5 and env.enemies[e].health > 0:
                tagger = rng.randrange(env.n_agents)
                env.enemy_tags[e] = tagger
                for a in range(env.n_agents):
                    if a == tagger or rng.random() < 0.7:
                        env.obs_enemies[e, a] = 1
    if env.conic_fov:
        # Each agent looks along one of SMACv2's canonical directions (its FOV actions).
        picks = [rng.randrange(env.n_fov_actions) for _ in range(env.n_agents)]
        env.fov_directions = env.canonical_fov_directions[picks].copy()
    masked = None
    if getattr(env, "_mask_probability", None) is not None:
        # SMACv2's MaskDistribution: 0 with probability mask_probability, and an enemy
        # whose entry is 0 shows its health and type.
        masked = [[int(rng.random() >= env._mask_probability) for _ in range(env.n_enemies)]
                  for _ in range(env.n_agents)]
        env.enemy_mask = np.array(masked)
        env.mask_enemies = True
    tags_before = [t for t in env.enemy_tags]
    seen_before = env.obs_enemies.astype(int).tolist()
    order = list(range(env.n_agents))
    rng.shuffle(order)
    obs = [None] * env.n_agents
    for a in order:
        obs[a] = rounded(env.get_obs_agent(a, fully_observable=env.fully_observable))
    state = rounded(env.get_state())
    avail = [list(map(int, env.get_avail_agent_actions(a))) for a in range(env.n_agents)]
    return {
        "map_x": 32, "map_y": 32, "playable_w": 32, "playable_h": 32,
        "allies": [unit_json(u) for u in env.agents.values()],
        "enemies": [unit_json(u) for u in env.enemies.values()],
        "last_action": last, "episode_step": env._episode_steps,
        "enemy_tags_before": tags_before, "obs_enemies_before": seen_before,
        "agent_order": order,
        "fov_directions": env.fov_directions.tolist() if env.conic_fov else None,
        "enemy_mask": masked,
        "obs": obs, "state": state, "avail_actions": avail,
        "enemy_tags_after": [t for t in env.enemy_tags],
        "obs_enemies_after": env.obs_enemies.astype(int).tolist(),
    }


GEN_POOLS = {
    "terran": (["marine", "marauder", "medivac"], [0.45, 0.45, 0.1]),
    "protoss": (["stalker", "zealot", "colossus"], [0.45, 0.45, 0.1]),
    "zerg": (["zergling", "baneling", "hydralisk"], [0.45, 0.1, 0.45]),
}
SMACV2_DEFAULTS = {"obs_own_pos": True, "use_unit_ranges": True, "min_attack_range": 2}

# (arena map name, SMACv2 map, n, m, options, team_gen observe)
SCENARIOS = [
    ("terran_5_vs_5", "10gen_terran", 5, 5, SMACV2_DEFAULTS, True),
    ("protoss_5_vs_5", "10gen_protoss", 5, 5, SMACV2_DEFAULTS, True),
    ("zerg_5_vs_5", "10gen_zerg", 5, 5, SMACV2_DEFAULTS, True),
    ("terran_10_vs_11", "10gen_terran", 10, 11, SMACV2_DEFAULTS, True),
    ("protoss_5_vs_5+unobserved_types", "10gen_protoss", 5, 5, SMACV2_DEFAULTS, False),
    ("zerg_5_vs_5+prob_obs_enemy_0", "10gen_zerg", 5, 5,
     {**SMACV2_DEFAULTS, "prob_obs_enemy": 0.0, "action_mask": False}, True),
    ("terran_5_vs_5+fully_observable", "10gen_terran", 5, 5,
     {**SMACV2_DEFAULTS, "fully_observable": True, "min_attack_range": 3}, True),
    ("protoss_5_vs_5+conic_fov", "10gen_protoss", 5, 5, {**SMACV2_DEFAULTS, "conic_fov": True}, True),
    ("terran_10_vs_11+conic_fov", "10gen_terran", 10, 11,
     {**SMACV2_DEFAULTS, "conic_fov": True, "num_fov_actions": 8, "action_mask": False}, True),
    ("zerg_5_vs_5+enemy_mask", "10gen_zerg", 5, 5, {**SMACV2_DEFAULTS, "mask_probability": 0.5}, True),
    # Classic maps under SMACv2's code, where it runs. Its marines branch sets
    # marine_id = min_unit_type + 4, an id no marine ally has, so use_unit_ranges raises
    # KeyError on marine maps (3m and 8m_vs_9m run with own position only); and its
    # get_unit_type_id lost SMAC's `else`, so an ally on a map with unit type bits
    # (2s3z) indexes past its features (IndexError). Both are recorded as errors. (On MMM
    # maps the same lost branch reads every ally as type 2 without an error; not kept.)
    ("3m", "3m", None, None, {"obs_own_pos": True}, True),
    ("8m_vs_9m", "8m_vs_9m", None, None, {"obs_own_pos": True}, True),
    ("3s_vs_5z", "3s_vs_5z", None, None, SMACV2_DEFAULTS, True),
    ("8m_vs_9m+unit_ranges", "8m_vs_9m", None, None, SMACV2_DEFAULTS, True),
    ("2s3z", "2s3z", None, None, SMACV2_DEFAULTS, True),
]


def classic_kinds(env, ally):
    table = {
        "3m": (["marine"] * 3, ["marine"] * 3),
        "3s_vs_5z": (["stalker"] * 3, ["zealot"] * 5),
        "8m_vs_9m": (["marine"] * 8, ["marine"] * 9),
        "2s3z": (["stalker"] * 2 + ["zealot"] * 3, ["stalker"] * 2 + ["zealot"] * 3),
    }
    return table[env.map_name][0 if ally else 1]


def main():
    out_path = sys.argv[1]
    rng = random.Random(20261224)
    np.random.seed(20261224)
    maps = {}
    for name, smacv2_map, n, m, options, observe in SCENARIOS:
        env = make_env(smacv2_map, options, n, m, observe)
        cases, error = [], None
        for k in range(12):
            if smacv2_map.startswith("10gen_"):
                kinds, weights = GEN_POOLS[env.map_type.split("_")[0]]
                allies = rng.choices(kinds, weights, k=env.n_agents)
                enemies = allies + rng.choices(kinds, weights, k=env.n_enemies - env.n_agents)
                # SMACv2 numbers its agents in unit-type order (init_units sorts them).
                allies.sort(key=lambda kind: GEN_ORDER.index(kind))
            else:
                allies, enemies = classic_kinds(env, True), classic_kinds(env, False)
            try:
                cases.append(run_case(env, rng, allies, enemies, spotted_before=k % 2 == 1))
            except (IndexError, KeyError) as e:
                error = f"{type(e).__name__}: {e}"
                break
        maps[name] = {
            "error": error,
            "smacv2_map": smacv2_map, "options": options, "observe_types": observe,
            "n_agents": env.n_agents, "n_enemies": env.n_enemies,
            "n_actions": env.n_actions, "obs_shape": env.get_obs_size(),
            "state_shape": env.get_state_size(), "episode_limit": env.episode_limit,
            "map_x": 32, "map_y": 32, "cases": cases,
        }
    source = ("SMACv2's StarCraft2Env (github.com/oxwhirl/smacv2 @ "
              + os.environ.get("SMACV2_COMMIT", "unknown")
              + ") via scripts/smacv2-vectors.py: get_obs_agent in agent_order, get_state, "
              "get_avail_agent_actions on synthetic units, pysc2 stubbed")
    with open(out_path, "w") as f:
        json.dump({"source": source, "maps": maps}, f, separators=(",", ":"))
    print(f"wrote {out_path}: " + ", ".join(
        f"{k} {v['obs_shape']}/{v['state_shape']}" + (f" ({v['error']})" if v["error"] else "")
        for k, v in maps.items()))


if __name__ == "__main__":
    main()
