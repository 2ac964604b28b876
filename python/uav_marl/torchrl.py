"""TorchRL ``EnvBase`` over the batched kernel (``torchrl.envs.utils.check_env_specs`` passes).

``batch_size = (E,)``; one agent group ``uav`` with ``("uav", "observation")`` ``[E, N, D]``,
``("uav", "action")`` ``[E, N]`` (categorical, 0..4) and ``("uav", "reward")`` ``[E, N, 1]``;
``state`` ``[E, S]`` for centralized critics; ``done``, ``terminated`` (all tasks done or no
UAV left) and ``truncated`` (the step limit) ``[E, 1]`` kept apart; ``completion`` ``[E, 1]``,
the ended episodes' completed tasks / tasks (NaN where no episode ended). Ended environments
restart only through ``reset`` with ``_reset`` (TorchRL's collectors and ``rollout`` do that).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ._core import VecEnv

GROUP = "uav"


class UavMarlEnv(EnvBase):
    """E multi-UAV environments as one TorchRL environment (``config``, ``set``, ``seed`` and
    ``split`` as in :class:`uav_marl.VecEnv`)."""

    batch_locked = True

    def __init__(
        self,
        num_envs: int = 1,
        config=None,
        set: dict | None = None,
        seed: int = 0,
        split: str = "train",
        device="cpu",
        render_mode=None,
    ):
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self._args = dict(config=config, num_envs=num_envs, set=set, split=split, auto_reset=False, render_mode=render_mode)
        self._env = VecEnv(seed=seed, **self._args)
        e, n, d = num_envs, self._env.num_uavs, self._env.obs_dim
        self.n_agents = n
        self.agent_names = [f"uav_{i}" for i in range(n)]
        self.group_map = {GROUP: self.agent_names}
        self.observation_spec = Composite(
            {
                GROUP: Composite(observation=Unbounded(shape=(e, n, d), dtype=torch.float32, device=device), shape=(e, n)),
                "state": Unbounded(shape=(e, self._env.state_dim), dtype=torch.float32, device=device),
                "completion": Unbounded(shape=(e, 1), dtype=torch.float32, device=device),
            },
            shape=(e,),
        )
        self.action_spec = Composite(
            {
                GROUP: Composite(
                    action=Categorical(n=self._env.num_actions, shape=(e, n), dtype=torch.int64, device=device),
                    shape=(e, n),
                )
            },
            shape=(e,),
        )
        self.reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded(shape=(e, n, 1), dtype=torch.float32, device=device), shape=(e, n))},
            shape=(e,),
        )
        flag = Categorical(n=2, shape=(e, 1), dtype=torch.bool, device=device)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(e,))

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(array).to(self.device)

    def _observation(self, obs: np.ndarray, completion: np.ndarray) -> dict:
        return {
            GROUP: TensorDict({"observation": self._tensor(obs)}, batch_size=obs.shape[:2], device=self.device),
            "state": self._tensor(self._env.state()),
            "completion": self._tensor(completion.reshape(-1, 1)),
        }

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        e = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            obs = self._env.reset()
        else:
            obs = self._env.reset(mask=mask.reshape(e).cpu().numpy().astype(bool))
        flags = torch.zeros((e, 1), dtype=torch.bool, device=self.device)
        out = self._observation(obs, np.full(e, np.nan, np.float32))
        out.update(done=flags, terminated=flags.clone(), truncated=flags.clone())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((GROUP, "action")).cpu().numpy()
        obs, rewards, terminated, truncated, info = self._env.step(actions)
        out = self._observation(obs, info["completion"])
        out[GROUP]["reward"] = self._tensor(rewards[..., None])
        term, trunc = self._tensor(terminated[:, None]), self._tensor(truncated[:, None])
        out.update(done=term | trunc, terminated=term, truncated=trunc)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None):
        # A fresh batch on seed's streams, so that the next reset gives their first layouts.
        self._env = VecEnv(seed=0 if seed is None else seed, **self._args)

    def render(self, mode: str = "rgb_array"):
        return torch.from_numpy(self._env.render())
