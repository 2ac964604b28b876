"""uav_marl: the batched multi-UAV cooperative task-assignment environment of ``uav-marl``.

The paper's task model (UAVs, task points, obstacles with a safety buffer, UAV-UAV collisions,
a base station with Friis communication energy; 5 discrete actions, 35-step episodes) as one
batched environment over the crate's fused CPU kernel, with numpy arrays in and out::

    import numpy as np
    import uav_marl

    env = uav_marl.VecEnv(num_envs=1024, seed=0)           # the paper's config (Table 2)
    obs = env.reset()                                      # [E, N, D] float32
    rng = np.random.default_rng(0)
    for _ in range(35):
        actions = rng.integers(0, 5, size=(env.num_envs, env.num_uavs))
        obs, rewards, terminated, truncated, info = env.step(actions)
    print(uav_marl.evaluate(uav_marl.oracle_policy, seed=0))   # = uav-marl eval --policy oracle

Training from Python: ``uav_marl.train(out="runs/masac", episodes=50_000)`` runs the Rust
trainer as ``uav-marl train`` does and returns the test evaluation. A trained run:
``uav_marl.Policy.load("runs/masac")`` acts with the run's networks
(``policy(obs)`` gives ``[E, N]`` greedy actions; ``uav_marl.evaluate(policy, seed=0)`` equals
``uav-marl eval --checkpoint runs/masac --seed 0``), and ``uav_marl.load_metrics("runs/masac")``
reads its training log.

Adapters: :mod:`uav_marl.pettingzoo` (``ParallelEnv``), :mod:`uav_marl.gymnasium` (EPyMARL's
``gymma`` form and a vector entry point), :mod:`uav_marl.torchrl` (``EnvBase``) and
:mod:`uav_marl.benchmarl` (a ``TaskClass``); each imports its library only when used.
"""

from ._core import PAPER_CONFIG_TOML, Policy, VecEnv, eval_metrics, train
from .evaluate import evaluate, local_oracle_policy, oracle_policy, random_policy
from .runs import load_metrics

__all__ = [
    "VecEnv",
    "Policy",
    "evaluate",
    "load_metrics",
    "train",
    "oracle_policy",
    "local_oracle_policy",
    "random_policy",
    "eval_metrics",
    "PAPER_CONFIG_TOML",
]

ACTIONS = ("front", "back", "left", "right", "hover")
"""The 5 discrete actions, by index: thrust along +y, -y, -x, +x, or brake."""

try:  # Gymnasium registration, when Gymnasium is installed.
    from .gymnasium import register as _register_gymnasium
except ImportError:  # pragma: no cover - Gymnasium is optional
    pass
else:
    _register_gymnasium()
