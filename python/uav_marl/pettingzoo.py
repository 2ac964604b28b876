"""PettingZoo ``ParallelEnv`` of one environment (``pettingzoo.test.parallel_api_test`` passes).

Every UAV stays in ``agents`` until the episode ends (a crashed or finished UAV is told apart by
its observation's flags, values 4 and 5), then all leave together, as TorchRL's and
BenchMARL's multi-agent wrappers expect.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ._core import VecEnv


class UavMarlParallelEnv(ParallelEnv):
    """One multi-UAV environment with agents ``uav_0 .. uav_{N-1}``.

    ``config``, ``set`` and ``split`` are :class:`uav_marl.VecEnv`'s; ``reset(seed=S)`` starts
    the layout stream of seed ``S`` (environment 0 of ``uav-marl train --seed S``).
    """

    metadata = {"name": "uav_marl_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(self, config=None, set: dict | None = None, seed: int = 0, split: str = "train", render_mode=None):
        self._env = VecEnv(config, num_envs=1, seed=seed, set=set, split=split, auto_reset=False, render_mode=render_mode)
        self.render_mode = render_mode
        self.possible_agents = [f"uav_{i}" for i in range(self._env.num_uavs)]
        self.agents = list(self.possible_agents)
        self._obs_space = spaces.Box(*self._env.observation_bounds(), dtype=np.float32)
        self._act_space = spaces.Discrete(self._env.num_actions)
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(self._env.state_dim,), dtype=np.float32)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    def _split(self, obs: np.ndarray) -> dict:
        return {a: obs[0, i] for i, a in enumerate(self.possible_agents)}

    def reset(self, seed=None, options=None):
        obs = self._env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return self._split(obs), {a: {} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise ValueError("the episode has ended: call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {missing}")
        acts = np.array([[actions[a] for a in self.possible_agents]])
        obs, rewards, terminated, truncated, info = self._env.step(acts)
        agents = self.agents
        term, trunc = bool(terminated[0]), bool(truncated[0])
        infos = {a: {} for a in agents}
        if term or trunc:
            self.agents = []
        return (
            self._split(obs),
            {a: float(rewards[0, i]) for i, a in enumerate(agents)},
            {a: term for a in agents},
            {a: trunc for a in agents},
            infos,
        )

    def state(self) -> np.ndarray:
        return self._env.state()[0]

    def render(self):
        return self._env.render() if self.render_mode == "rgb_array" else None

    def close(self):
        pass


def parallel_env(**kwargs) -> UavMarlParallelEnv:
    """The environment, as PettingZoo modules name their constructor."""
    return UavMarlParallelEnv(**kwargs)
