"""Gymnasium forms of the environment.

- :class:`UavMarlGymEnv`, one environment in the multi-agent form EPyMARL's ``gymma`` loads:
  ``observation_space`` a ``Tuple`` of ``Box``, ``action_space`` a ``Tuple`` of ``Discrete(5)``,
  ``n_agents``, ``step(actions)`` with one action per UAV returning a tuple of observations,
  a list of per-UAV rewards, ``terminated``, ``truncated`` and ``info``; ``state()`` for
  centralized critics. Registered as ``uav_marl/UavMarl-v0`` when :mod:`uav_marl` is imported
  (``gym.make("uav_marl/UavMarl-v0")``; EPyMARL: ``env_args.key="uav_marl:uav_marl/UavMarl-v0"``).
- :class:`UavMarlVectorEnv`, the whole batch as a Gymnasium ``VectorEnv`` (observations
  ``[E, N, D]``, actions ``[E, N]``, rewards ``[E, N]``), made by
  ``gym.make_vec("uav_marl/UavMarl-v0", num_envs=E, vectorization_mode="vector_entry_point")``;
  ended environments restart in the same step (``final_obs`` in ``info``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from ._core import VecEnv

ENV_ID = "uav_marl/UavMarl-v0"


class UavMarlGymEnv(gym.Env):
    """One multi-UAV environment (``config``, ``set``, ``seed`` and ``split`` as in
    :class:`uav_marl.VecEnv`); ``reset(seed=S)`` starts seed ``S``'s layout stream."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, config=None, set: dict | None = None, seed: int = 0, split: str = "train", render_mode=None):
        self._env = VecEnv(config, num_envs=1, seed=seed, set=set, split=split, auto_reset=False, render_mode=render_mode)
        self.render_mode = render_mode
        self.n_agents = self._env.num_uavs
        self.state_size = self._env.state_dim
        box = spaces.Box(*self._env.observation_bounds(), dtype=np.float32)
        self.observation_space = spaces.Tuple([box] * self.n_agents)
        self.action_space = spaces.Tuple([spaces.Discrete(self._env.num_actions)] * self.n_agents)
        self._ended = False

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        obs = self._env.reset(seed=seed)
        self._ended = False
        return tuple(obs[0]), {}

    def step(self, actions):
        if self._ended:
            raise ValueError("the episode has ended: call reset() first")
        acts = np.asarray(actions)
        if acts.shape != (self.n_agents,):
            raise ValueError(f"step takes one action per UAV ({self.n_agents}), got shape {acts.shape}")
        obs, rewards, terminated, truncated, info = self._env.step(acts[None])
        self._ended = bool(terminated[0] or truncated[0])
        out_info = {k: info[k][0] for k in ("r_f", "r_l", "r_c", "energy_j")}
        if self._ended:
            out_info.update({k: float(info[k][0]) for k in ("completion", "crashes", "energy", "steps", "return")})
        return tuple(obs[0]), [float(r) for r in rewards[0]], bool(terminated[0]), bool(truncated[0]), out_info

    def state(self) -> np.ndarray:
        """The global state of the config's ``train.critic_state``."""
        return self._env.state()[0]

    def render(self):
        return self._env.render() if self.render_mode == "rgb_array" else None


class UavMarlVectorEnv(VectorEnv):
    """E environments as one Gymnasium ``VectorEnv`` over the batched kernel."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

    def __init__(
        self,
        num_envs: int = 1,
        config=None,
        set: dict | None = None,
        seed: int = 0,
        split: str = "train",
        render_mode=None,
        max_episode_steps: int | None = None,
    ):
        self._env = VecEnv(config, num_envs=num_envs, seed=seed, set=set, split=split, render_mode=render_mode)
        if max_episode_steps is not None and max_episode_steps != self._env.max_steps:
            raise ValueError(
                f"episodes last the config's {self._env.max_steps} steps; set another length with "
                f"set={{'scenario.max_steps': {max_episode_steps}}}"
            )
        self.num_envs = num_envs
        self.render_mode = render_mode
        n = self._env.num_uavs
        low, high = self._env.observation_bounds()
        self.single_observation_space = spaces.Box(np.tile(low, (n, 1)), np.tile(high, (n, 1)), dtype=np.float32)
        self.single_action_space = spaces.MultiDiscrete([self._env.num_actions] * n)
        self.observation_space = spaces.Box(
            np.tile(low, (num_envs, n, 1)), np.tile(high, (num_envs, n, 1)), dtype=np.float32
        )
        self.action_space = spaces.MultiDiscrete(np.full((num_envs, n), self._env.num_actions))

    def reset(self, *, seed=None, options=None):
        seed = seed[0] if isinstance(seed, (list, tuple)) else seed
        return self._env.reset(seed=seed), {}

    def step(self, actions):
        obs, rewards, terminated, truncated, info = self._env.step(actions)
        ended = info["ended"]
        info["_final_obs"] = ended
        return obs, rewards, terminated, truncated, info

    def state(self) -> np.ndarray:
        return self._env.state()

    def render(self):
        return self._env.render() if self.render_mode == "rgb_array" else None


def register() -> None:
    """Registers ``uav_marl/UavMarl-v0`` with Gymnasium (done on importing :mod:`uav_marl`)."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="uav_marl.gymnasium:UavMarlGymEnv",
            vector_entry_point="uav_marl.gymnasium:UavMarlVectorEnv",
            disable_env_checker=False,
        )
