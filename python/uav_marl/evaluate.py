"""Test episodes scored as ``uav-marl eval`` scores them, for policies written in Python."""

from __future__ import annotations

import tomllib
from typing import Callable

import numpy as np

from ._core import VecEnv, eval_metrics

Policy = Callable[[np.ndarray, VecEnv], np.ndarray]
"""A policy maps observations ``[E, N, D]`` (and the batch, for state-based references) to
actions ``[E, N]`` (integers 0..4)."""


def oracle_policy(obs: np.ndarray, env: VecEnv) -> np.ndarray:
    """The oracle (Hungarian assignment and an obstacle-aware planner), ``eval --policy oracle``."""
    return env.oracle_actions()


def local_oracle_policy(obs: np.ndarray, env: VecEnv) -> np.ndarray:
    """The oracle's planner on each UAV's own view (itself and the UAVs it senses), a reference
    for decentralized execution: ``eval --policy local-oracle``."""
    return env.local_oracle_actions()


_RANDOM = np.random.default_rng(0)


def random_policy(obs: np.ndarray, env: VecEnv) -> np.ndarray:
    """Uniformly random actions from a numpy stream of this module (not the CLI's device stream)."""
    return _RANDOM.integers(0, env.num_actions, size=obs.shape[:2])


def evaluate(
    policy: Policy,
    *,
    seed: int = 0,
    episodes: int = 500,
    num_envs: int | None = None,
    config=None,
    set: dict | None = None,
    return_episodes: bool = False,
):
    """Scores ``policy`` on the held-out test layouts of ``seed``, as ``uav-marl eval --seed SEED
    --episodes EPISODES --envs NUM_ENVS`` does: the same layouts (``split="test"``), each
    environment contributing its first ``episodes / E`` episodes (the first ``episodes % E``
    environments one more), and the same metrics (``completion_rate`` = completed tasks / tasks
    averaged over episodes, Table 3; ``all_done_rate``, ``crash_rate``, ``mean_crashes``,
    ``mean_return``, ``mean_energy_j``, ``mean_steps``).

    ``num_envs`` defaults to the CLI's ``min(episodes, 256)``. With ``return_episodes`` it also
    returns the per-episode rows ``[episodes, 5]`` (completed, crashes, energy_j, steps, return).
    A trained run's :class:`uav_marl.Policy` is scored on its run's config unless ``config`` is
    given, as ``uav-marl eval --checkpoint RUN`` scores it.
    """
    if config is None and isinstance(getattr(policy, "config", None), str):
        config = tomllib.loads(policy.config)  # the run's whole config, as a dict of tables
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1 (got {episodes})")
    n = min(num_envs if num_envs is not None else min(episodes, 256), episodes)
    if n < 1:
        raise ValueError(f"num_envs must be at least 1 (got {num_envs})")
    env = VecEnv(config, num_envs=n, seed=seed, set=set, split="test")
    quota = np.array([episodes // n + (e < episodes % n) for e in range(n)])
    taken = np.zeros(n, dtype=np.int64)
    rows: list[list[np.ndarray]] = [[] for _ in range(n)]
    obs = env.reset()
    collected = 0
    while collected < episodes:
        obs, _, _, _, info = env.step(policy(obs, env))
        ended = info["ended"] & (taken < quota)
        for e in np.flatnonzero(ended):
            rows[e].append(
                np.array([info[k][e] for k in ("completed", "crashes", "energy", "steps", "return")], np.float32)
            )
        taken += ended
        collected += int(ended.sum())
    flat = np.array([r for per_env in rows for r in per_env], dtype=np.float32)
    metrics = eval_metrics(flat.tolist(), env.num_tasks)
    return (metrics, flat) if return_episodes else metrics
