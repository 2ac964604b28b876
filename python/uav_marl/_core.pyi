"""Type hints of the compiled extension (see python/src/lib.rs)."""

from os import PathLike
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

PAPER_CONFIG_TOML: str

def train(
    config: str | PathLike[str] | dict[str, Any] | None = None,
    *,
    algo: str | None = None,
    set: dict[str, Any] | None = None,
    out: str | PathLike[str] = "runs/masac",
    seed: int = 0,
    seeds: list[int] | None = None,
    episodes: int | None = None,
    resume: str | PathLike[str] | None = None,
    init_from: str | PathLike[str] | None = None,
    overwrite: bool = False,
    eval_episodes: int = 500,
    render_at: list[int] | None = None,
    backend: str | None = None,
    progress: bool = True,
    watch_sigint: bool = True,
) -> dict[str, Any] | list[dict[str, Any]]: ...

class Policy:
    """A trained run's policy through the crate's networks (its last checkpoint)."""

    @staticmethod
    def load(run_dir: str | PathLike[str], *, sample: bool = False, seed: int | None = None) -> Policy: ...
    def __call__(self, obs: npt.NDArray[np.float32], env: Any = None) -> npt.NDArray[np.int64]: ...
    def logits(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...
    @property
    def config(self) -> str: ...
    @property
    def algorithm(self) -> str: ...
    @property
    def num_uavs(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...

class VecEnv:
    """E multi-UAV task-assignment environments stepping in lockstep on the fused CPU kernel."""

    def __init__(
        self,
        config: None | str | PathLike[str] | dict[str, Any] = None,
        num_envs: int = 1,
        seed: int = 0,
        set: dict[str, Any] | None = None,
        split: Literal["train", "test"] = "train",
        auto_reset: bool = True,
        render_mode: Literal["rgb_array"] | None = None,
    ) -> None: ...
    def reset(self, seed: int | None = None, mask: npt.ArrayLike | None = None) -> npt.NDArray[np.float32]: ...
    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        dict[str, np.ndarray],
    ]: ...
    def observe(self) -> npt.NDArray[np.float32]: ...
    def state(self, kind: Literal["observations", "entities"] | None = None) -> npt.NDArray[np.float32]: ...
    def oracle_actions(self) -> npt.NDArray[np.int64]: ...
    def local_oracle_actions(self) -> npt.NDArray[np.int64]: ...
    def render(self, size: int = 600) -> npt.NDArray[np.uint8]: ...
    def observation_bounds(self) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def num_uavs(self) -> int: ...
    @property
    def num_tasks(self) -> int: ...
    @property
    def num_obstacles(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def state_dim(self) -> int: ...
    @property
    def num_actions(self) -> int: ...
    @property
    def max_steps(self) -> int: ...
    @property
    def seed(self) -> int: ...
    @property
    def split(self) -> str: ...
    @property
    def auto_reset(self) -> bool: ...
    @property
    def config_toml(self) -> str: ...
    @property
    def layout_failures(self) -> int: ...

def eval_metrics(rows: list[list[float]], n_tasks: int) -> dict[str, float]: ...
def reference_rollout(
    actions: npt.ArrayLike,
    config: Any = None,
    set: dict[str, Any] | None = None,
    seed: int = 0,
    split: str = "train",
    engine: Literal["fused", "tensor"] = "fused",
) -> dict[str, np.ndarray]: ...
def reference_eval_oracle(
    seed: int = 0,
    episodes: int = 500,
    num_envs: int | None = None,
    config: Any = None,
    set: dict[str, Any] | None = None,
    local: bool = False,
) -> dict[str, float]: ...
def kernel_steps_per_second(
    num_envs: int, steps: int, config: Any = None, set: dict[str, Any] | None = None, seed: int = 0
) -> float: ...
