#!/usr/bin/env python3
"""BenchMARL's MAPPO training speed on uav-marl's task model: frames (environment steps) per second.

    python benches/benchmarl_fps.py --envs 1024 --iterations 8
    python benches/benchmarl_fps.py --shape benchmarl --iterations 8

One timed iteration is what `benches/ppo.rs` times for ours: one collection of `--envs`
environments x `--steps` lockstep steps by the current policy, then its update. With
`--shape ours` (the default) BenchMARL's MAPPO gets our rollout's shape (`ppo.rollout_steps`
4, `ppo.epochs` 5, `ppo.minibatches` 8); with `--shape benchmarl` its own defaults (6,000
frames per collection over 10 environments, 45 minibatch iterations of 400). Networks as Table 2
(two layers of 128), on the CPU. The environment is `uav_marl.benchmarl.UavMarlTask` through the
Python package, so BenchMARL steps the same batched engine as our trainer.

Iteration times are the intervals between BenchMARL's `on_batch_collected` callbacks (each
holds one update and the next collection); the first `--warmup` intervals are dropped.
`benches/ppo_vs_benchmarl.sh` runs this beside `cargo bench --bench ppo` in one sitting, so the
ratio of the two is one measurement. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import tempfile
import time

import torch

from benchmarl.experiment.callback import Callback
from uav_marl.benchmarl import UavMarlTask

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from reference_runs import WIDTH, algorithm_config  # noqa: E402

# Our MAPPO's defaults (configs/paper.toml [ppo]).
OURS = {"steps": 4, "epochs": 5, "minibatches": 8}


class Clock(Callback):
    """The wall time at each collected batch."""

    def __init__(self):
        super().__init__()
        self.stamps: list[float] = []

    def on_batch_collected(self, batch):
        self.stamps.append(time.perf_counter())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", choices=("ours", "benchmarl"), default="ours", help="the rollout and update shape (see above)")
    ap.add_argument("--envs", type=int, default=1024, help="environments per collection (--shape ours)")
    ap.add_argument("--steps", type=int, default=OURS["steps"], help="lockstep steps per collection (--shape ours)")
    ap.add_argument("--iterations", type=int, default=8, help="timed iterations")
    ap.add_argument("--warmup", type=int, default=1, help="iterations before the timed ones")
    ap.add_argument("--threads", type=int, help="torch's intra-op threads (default: torch's own)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.envs < 1 or args.steps < 1 or args.iterations < 1 or args.warmup < 0:
        sys.exit("--envs, --steps and --iterations must be at least 1, --warmup at least 0")
    if args.threads is not None:
        torch.set_num_threads(args.threads)

    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    algo = algorithm_config("mappo")
    if args.shape == "ours":
        batch = args.envs * args.steps
        cfg.on_policy_collected_frames_per_batch = batch
        cfg.on_policy_n_envs_per_worker = args.envs
        cfg.on_policy_n_minibatch_iters = OURS["epochs"]
        cfg.on_policy_minibatch_size = max(1, batch // OURS["minibatches"])
    else:
        # TorchRL rounds a batch up to whole lockstep steps of the environments.
        envs = cfg.on_policy_n_envs_per_worker
        cfg.on_policy_collected_frames_per_batch = -(-cfg.on_policy_collected_frames_per_batch // envs) * envs
    batch = cfg.on_policy_collected_frames_per_batch
    intervals = args.warmup + args.iterations
    # One more collection than intervals: the last interval ends at its collection.
    cfg.max_n_frames = (intervals + 1) * batch
    cfg.gamma = 0.99
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.evaluation = False
    cfg.render = False
    cfg.loggers = []
    cfg.create_json = False
    cfg.checkpoint_interval = 0
    cfg.checkpoint_at_end = False
    model = MlpConfig.get_from_yaml()
    model.num_cells = [WIDTH, WIDTH]
    clock = Clock()
    with tempfile.TemporaryDirectory() as tmp:
        cfg.save_folder = tmp
        exp = Experiment(
            task=UavMarlTask(),
            algorithm_config=algo,
            model_config=model,
            critic_model_config=model,
            seed=args.seed,
            config=cfg,
            callbacks=[clock],
        )
        exp.run()
    gaps = [b - a for a, b in zip(clock.stamps, clock.stamps[1:])][args.warmup :]
    if not gaps:
        sys.exit(f"BenchMARL collected {len(clock.stamps)} batches: too few to time")
    median = statistics.median(gaps)
    import benchmarl
    import torchrl

    print(
        json.dumps(
            {
                "reference": "BenchMARL mappo",
                "versions": {"benchmarl": getattr(benchmarl, "__version__", "?"), "torchrl": torchrl.__version__, "torch": torch.__version__},
                "torch_threads": torch.get_num_threads(),
                "shape": args.shape,
                "envs": cfg.on_policy_n_envs_per_worker,
                "frames_per_batch": batch,
                "minibatch_iters": cfg.on_policy_n_minibatch_iters,
                "minibatch_size": cfg.on_policy_minibatch_size,
                "timed_iterations": len(gaps),
                "seconds_per_iteration": {"min": min(gaps), "median": median, "max": max(gaps)},
                "frames_per_s": batch / median,
            }
        )
    )


if __name__ == "__main__":
    main()
