"""The PettingZoo wrapper passes PettingZoo's own parallel API test."""

import numpy as np
import pytest

pettingzoo = pytest.importorskip("pettingzoo", reason="the optional extra: pip install './python[pettingzoo]'")
from pettingzoo.test import parallel_api_test  # noqa: E402

from clmarl.pettingzoo import StarCraft2ParallelEnv  # noqa: E402


@pytest.mark.parametrize("map_name", ["3m", "2s3z"])
def test_pettingzoos_parallel_api_test_passes(map_name):
    env = StarCraft2ParallelEnv(map_name=map_name, illegal_action="replace", seed=1)
    parallel_api_test(env, num_cycles=400)


def test_masked_actions_play_a_battle_to_its_end():
    env = StarCraft2ParallelEnv(map_name="3m", seed=4)
    obs, infos = env.reset(seed=4)
    rng = np.random.default_rng(4)
    steps = 0
    while env.agents:
        actions = {a: int(rng.choice(np.nonzero(o["action_mask"])[0])) for a, o in obs.items()}
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        assert len(set(rewards.values())) == 1, "one team reward"
    assert all(terms.values()) != all(truncs.values())
    assert steps <= 60
    # The same seed plays the same battle.
    obs2, _ = env.reset(seed=4)
    first, _ = StarCraft2ParallelEnv(map_name="3m", seed=4).reset(seed=4)
    assert all(np.array_equal(first[a]["observation"], obs2[a]["observation"]) for a in first)


def test_an_illegal_action_is_refused_by_default():
    env = StarCraft2ParallelEnv(map_name="3m")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent 0 cannot take action 0"):
        env.step({a: 0 for a in env.agents})
