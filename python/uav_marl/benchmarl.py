"""A BenchMARL task over :class:`uav_marl.torchrl.UavMarlEnv`, passed to ``Experiment``
directly (no edit to BenchMARL)::

    from benchmarl.algorithms import MasacConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from uav_marl.benchmarl import UavMarlTask

    Experiment(task=UavMarlTask(), algorithm_config=MasacConfig.get_from_yaml(),
               model_config=MlpConfig.get_from_yaml(), seed=0,
               config=ExperimentConfig.get_from_yaml()).run()

The task's ``config`` holds :class:`uav_marl.VecEnv`'s ``config`` (a path or dict) and
``set`` (dotted keys); ``split`` picks the layouts (``"test"``: ``eval``'s held-out ones).
"""

from __future__ import annotations

import copy
from typing import Callable, Dict, List, Optional

from benchmarl.environments.common import TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from .torchrl import GROUP, UavMarlEnv


class UavMarlTask(TaskClass):
    """The multi-UAV task assignment of ``uav-marl`` (by default the paper's scenario)."""

    def __init__(self, name: str = "paper", config: Optional[Dict] = None):
        super().__init__(name, config or {})

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: Optional[int], device) -> Callable[[], EnvBase]:
        if continuous_actions:
            raise ValueError("uav_marl has 5 discrete actions: use an algorithm with discrete actions")
        config = copy.deepcopy(self.config)
        return lambda: UavMarlEnv(
            num_envs=num_envs,
            config=config.get("config"),
            set=config.get("set"),
            split=config.get("split", "train"),
            seed=seed or 0,
            device=device,
        )

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return env._env.max_steps

    def group_map(self, env: EnvBase) -> Dict[str, List[str]]:
        return env.group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for key in ("state", "completion"):
            del spec[key]
        return spec

    def info_spec(self, env: EnvBase) -> Optional[Composite]:
        return None

    def state_spec(self, env: EnvBase) -> Optional[Composite]:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Optional[Composite]:
        return None

    @staticmethod
    def env_name() -> str:
        return "uav_marl"

    @staticmethod
    def log_info(batch) -> Dict[str, float]:
        completion = batch.get(("next", "completion"))
        ended = ~completion.isnan()
        if not ended.any():
            return {}
        return {"collection/uav_marl/completion": completion[ended].mean().item()}

    def __repr__(self):
        return f"UavMarlTask.{self.name}: (config={self.config})"


__all__ = ["UavMarlTask", "GROUP"]
