"""A PettingZoo ``ParallelEnv`` on the arena (the optional extra ``pettingzoo``).

Each agent's observation is PettingZoo's masked form, a dict of ``observation`` (SMAC's
features) and ``action_mask`` (its available actions); every agent gets the team's
reward, as in SMAC. Dead agents stay in ``agents`` until the battle ends (as in SMAC,
where they can only take the no-op), then every agent is terminated (a result) or
truncated (the time limit).

``illegal_action``: what an unavailable action does. ``"raise"`` (the default) is a
ValueError naming the agent, the action and the step; ``"replace"`` plays the no-op for
a dead agent and stop for a living one instead, for code that samples actions without
the mask (PettingZoo's own API test does).
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import StarCraft2Env

NO_OP, STOP = 0, 1


class StarCraft2ParallelEnv(ParallelEnv):
    metadata = {"name": "clmarl_smac_v0", "render_modes": []}

    def __init__(self, map_name: str = "3m", illegal_action: str = "raise", **kwargs: Any):
        if illegal_action not in ("raise", "replace"):
            raise ValueError(f"illegal_action must be 'raise' or 'replace', got {illegal_action!r}")
        self.env = StarCraft2Env(map_name=map_name, **kwargs)
        self.illegal_action = illegal_action
        self.render_mode = None
        info = self.env.get_env_info()
        self.possible_agents = [f"agent_{i}" for i in range(info["n_agents"])]
        self.agents = []
        obs = spaces.Box(-np.inf, np.inf, (info["obs_shape"],), np.float32)
        mask = spaces.Box(0, 1, (info["n_actions"],), np.int8)
        self._observation_space = spaces.Dict({"observation": obs, "action_mask": mask})
        self._action_space = spaces.Discrete(info["n_actions"])
        self.state_space = spaces.Box(-np.inf, np.inf, (info["state_shape"],), np.float32)
        self._seeded = False

    def observation_space(self, agent: str):
        return self._observation_space

    def action_space(self, agent: str):
        return self._action_space

    def _observations(self) -> Dict[str, Dict[str, np.ndarray]]:
        obs = self.env.get_obs_array()
        avail = self.env.get_avail_actions_array().astype(np.int8)
        return {a: {"observation": obs[i], "action_mask": avail[i]}
                for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        if seed is not None:
            self.env.seed_episodes(int(seed))
        self.env.reset()
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: Dict[str, int]):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset()")
        avail = self.env.get_avail_actions_array()
        chosen = []
        for i, agent in enumerate(self.possible_agents):
            if agent not in actions:
                raise ValueError(f"no action for {agent}: give one for every agent in env.agents")
            a = int(actions[agent])
            if self.illegal_action == "replace" and not (0 <= a < avail.shape[1] and avail[i, a]):
                a = STOP if avail[i, STOP] else NO_OP
            chosen.append(a)
        reward, done, info = self.env.step(chosen)
        truncated = bool(done and info.get("episode_limit", False))
        terminated = bool(done and not truncated)
        obs = self._observations()
        rewards = {a: float(reward) for a in self.agents}
        terminations = {a: terminated for a in self.agents}
        truncations = {a: truncated for a in self.agents}
        infos = {a: dict(info) for a in self.agents}
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self.env.get_state()

    def render(self):
        return None

    def close(self):
        self.env.close()


def parallel_env(**kwargs: Any) -> StarCraft2ParallelEnv:
    return StarCraft2ParallelEnv(**kwargs)
