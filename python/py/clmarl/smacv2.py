"""SMACv2's constructor arguments, as SMACv2 code passes them, for the arena.

SMACv2's own example (``StarCraftCapabilityEnvWrapper(capability_config=...,
map_name="10gen_terran", obs_own_pos=True, use_unit_ranges=True, min_attack_range=2)``)
runs unchanged: ``10gen_{race}`` with ``capability_config``'s ``n_units``/``n_enemies``
is the arena's ``{race}_{n}_vs_{m}``, its observation options go to the arena's SMACv2
featurisation, ``start_positions`` to its start distributions. An option the arena does
not offer is refused with why; a missing one takes SMACv2's constructor default, as in
SMACv2. The arena's own names for SMACv2 scenarios (``terran_5_vs_5``) play SMACv2's
scenario configs (``sc2_gen_*.yaml``) unless an option says otherwise.
"""

import json
from typing import Any, Dict, Optional, Tuple

from . import _clmarl

# SMACv2's observation options and its constructor defaults.
OPTIONS = {
    "obs_own_pos": False, "use_unit_ranges": False, "min_attack_range": 2,
    "fully_observable": False, "prob_obs_enemy": 1.0, "action_mask": True,
    "conic_fov": False, "num_fov_actions": 12,
}
# SMACv2's scenario configs (sc2_gen_*.yaml) where they differ from its constructor.
SCENARIO = {"obs_own_pos": True, "use_unit_ranges": True}
POOLS = {
    "terran": (["marine", "marauder", "medivac"], [0.45, 0.45, 0.1], ["medivac"]),
    "protoss": (["stalker", "zealot", "colossus"], [0.45, 0.45, 0.1], []),
    "zerg": (["zergling", "baneling", "hydralisk"], [0.45, 0.1, 0.45], ["baneling"]),
}
STARTS = ("surrounded_and_reflect", "surrounded", "reflect")


def _refuse_unoffered(kwargs: Dict[str, Any]) -> None:
    for key in list(kwargs):
        why = _clmarl.smacv2_refused(key)
        if why is None:
            continue
        value = kwargs.pop(key)
        raise ValueError(f"{key}={value!r} is not offered: {why}")


def _team_gen(race: str, cfg: Dict[str, Any]) -> bool:
    """SMACv2's ``team_gen`` config: only its default pool is drawn; ``observe``."""
    kinds, weights, exceptions = POOLS[race]
    if cfg.get("dist_type", "weighted_teams") != "weighted_teams":
        raise ValueError(f"team_gen dist_type={cfg['dist_type']!r}: the arena draws weighted_teams only")
    if list(cfg.get("unit_types", kinds)) != kinds or [float(w) for w in cfg.get("weights", weights)] != weights:
        raise ValueError(f"team_gen: the arena draws SMACv2's {race} pool only: unit_types={kinds}, weights={weights}")
    if list(cfg.get("exception_unit_types", exceptions)) != exceptions:
        raise ValueError(f"team_gen exception_unit_types: the arena uses SMACv2's {exceptions}")
    return bool(cfg.get("observe", True))


def _start_positions(cfg: Dict[str, Any]) -> str:
    kind = cfg.get("dist_type", "surrounded_and_reflect")
    if kind not in STARTS:
        raise ValueError(f"start_positions dist_type={kind!r}: give one of {', '.join(STARTS)}")
    if kind == "surrounded_and_reflect" and float(cfg.get("p", 0.5)) != 0.5:
        raise ValueError("start_positions p: the arena draws surrounded or reflect with p 0.5, SMACv2's")
    if (cfg.get("map_x", 32), cfg.get("map_y", 32)) != (32, 32):
        raise ValueError("start_positions map_x/map_y: SMACv2's generated maps are 32x32")
    return kind


def translate(map_name: str, kwargs: Dict[str, Any]) -> Tuple[str, Dict[str, Any]]:
    """(the arena's map name, the Arena's keyword arguments for SMACv2) from SMACv2's
    constructor arguments; SMACv2's are taken out of ``kwargs``, the rest left there."""
    _refuse_unoffered(kwargs)
    given = {k: kwargs.pop(k) for k in list(kwargs) if k in OPTIONS}
    capability = kwargs.pop("capability_config", None)
    starts: Optional[str] = None
    observe = True
    shown: Optional[float] = None
    race = None
    if map_name.startswith("10gen_"):
        race = map_name[len("10gen_"):]
        if race not in POOLS or not capability:
            raise ValueError(f"{map_name} needs capability_config with n_units and n_enemies, as in SMACv2")
    elif any(map_name.startswith(r + "_") for r in POOLS) and "_vs_" in map_name:
        race = map_name.split("_")[0]
        starts = "surrounded_and_reflect"
        given = {**OPTIONS, **SCENARIO, **given}
    if capability:
        capability = dict(capability)
        _refuse_unoffered(capability)
        n, m = capability.pop("n_units", None), capability.pop("n_enemies", None)
        if "team_gen" in capability:
            if race is None:
                raise ValueError("capability_config team_gen draws teams on a generated map (10gen_*) only")
            observe = _team_gen(race, capability.pop("team_gen"))
        if "start_positions" in capability:
            starts = _start_positions(capability.pop("start_positions"))
        if "enemy_mask" in capability:
            mask = capability.pop("enemy_mask")
            if mask.get("dist_type", "mask") != "mask":
                raise ValueError(f"enemy_mask dist_type={mask['dist_type']!r}: SMACv2's is 'mask'")
            shown = float(mask["mask_probability"])
        if capability:
            raise ValueError(f"capability_config: unknown keys {sorted(capability)}")
        if map_name.startswith("10gen_"):
            if not (isinstance(n, int) and isinstance(m, int)):
                raise ValueError("capability_config needs integer n_units and n_enemies")
            map_name = f"{race}_{n}_vs_{m}"
    if race is None and not given and starts is None and shown is None:
        return map_name, {}
    if shown is not None and race is None and not given and starts is None:
        given = dict(OPTIONS)
    options = {**OPTIONS, **given, "observe_types": observe, "enemy_mask": shown}
    options["min_attack_range"] = float(options["min_attack_range"])
    options["prob_obs_enemy"] = float(options["prob_obs_enemy"])
    return map_name, {"smacv2": json.dumps(options), "start_positions": starts}
