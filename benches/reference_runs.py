#!/usr/bin/env python3
"""BenchMARL's reference implementations trained on uav-marl's task model, scored as `uav-marl eval`.

    python benches/reference_runs.py --algo masac --seed 0 --out runs/ref/masac_0
    python benches/reference_runs.py --algo vdn --seed 0 --out runs/ref/vdn_0 --resume

Each run trains one BenchMARL 1.5 algorithm (from the package registry, unchanged) on
`uav_marl.benchmarl.UavMarlTask` (the paper's scenario by default, `--set KEY=VALUE` as the
CLI), then scores its greedy policy with `uav_marl.evaluate` on the 500 held-out test layouts of
`--seed` with eval's metric definitions, and writes `OUT/result.json`: the command, versions,
the settings that differ from BenchMARL's defaults and why, wall time and the metrics.

The budget is the project's: `--episodes` (50,000) episodes of at most 35 steps, so at most
`episodes x 35` frames, BenchMARL's unit (episodes that finish early make our own runs take
fewer steps; the frame budget is the upper bound). Width 128 and discount 0.99 as Table 2;
64 environments per collection batch as `train.envs`; off-policy algorithms make as many
optimizer steps per collected frame as ours (6 per lockstep step of 64 environments). With
`--resume` a run goes on from BenchMARL's last checkpoint in OUT.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np
import torch

import uav_marl
from benchmarl.experiment.callback import Callback
from uav_marl.benchmarl import GROUP, UavMarlTask

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from reference_result import close_interrupted_part, note_running_part, parse_set, write_result  # noqa: E402

ALGORITHMS = ("masac", "maddpg", "vdn", "qmix", "mappo", "ippo", "iql", "isac")  # maddpg: refused (continuous only)
ON_POLICY = ("mappo", "ippo")
# Ours: 6 updates per lockstep step of 64 environments (configs/paper.toml).
UPDATES_PER_FRAME = 6 / 64
ENVS = 64
WIDTH = 128


def algorithm_config(name: str):
    import benchmarl.algorithms as algos

    classes = {
        "masac": algos.MasacConfig,
        "maddpg": algos.MaddpgConfig,
        "vdn": algos.VdnConfig,
        "qmix": algos.QmixConfig,
        "mappo": algos.MappoConfig,
        "ippo": algos.IppoConfig,
        "iql": algos.IqlConfig,
        "isac": algos.IsacConfig,
    }
    return classes[name].get_from_yaml()


class PartProgress(Callback):
    """Keeps `OUT/part_running.json` current after every collection (BenchMARL pickles its
    callbacks with the experiment's config, so the experiment itself is left out of the state)."""

    def __init__(self, out: pathlib.Path):
        super().__init__()
        self.out = out
        self.start = time.time()

    def __getstate__(self):
        return {"out": self.out, "start": self.start, "experiment": None}

    def on_batch_collected(self, batch):
        note_running_part(self.out, self.experiment.total_frames, time.time() - self.start)


def experiment(args, out: pathlib.Path, restore: str | None):
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    changed = {}

    def change(key, value, why):
        setattr(cfg, key, value)
        changed[key] = {"value": value, "why": why}

    # TorchRL's collector rounds each batch up to a multiple of the environments (6,000 frames
    # become 6,016 with 64), while BenchMARL counts iterations and checkpoints in the frames it
    # was given: with a batch that is not a multiple, no checkpoint is ever written (the
    # interval is never hit) and the last iteration finds the collector exhausted. So the batch
    # is a whole number of lockstep steps and the budget a whole number of batches.
    key = "on_policy_collected_frames_per_batch" if args.algo in ON_POLICY else "off_policy_collected_frames_per_batch"
    batch = -(-getattr(cfg, key) // ENVS) * ENVS
    change(key, batch, f"a whole number of lockstep steps of {ENVS} environments ({getattr(cfg, key)} rounded up)")
    budget = args.frames or args.episodes * 35
    frames = -(-budget // batch) * batch
    change("max_n_frames", frames, f"{budget} frames ({args.episodes} episodes of at most 35 steps, the project's budget) rounded up to whole batches")
    change("gamma", 0.99, "Table 2")
    change("sampling_device", "cpu", "no GPU")
    change("train_device", "cpu", "no GPU")
    change("buffer_device", "cpu", "no GPU")
    if args.algo in ON_POLICY:
        change("on_policy_n_envs_per_worker", ENVS, "train.envs")
    else:
        change("off_policy_n_envs_per_worker", ENVS, "train.envs")
        steps = max(1, round(batch * UPDATES_PER_FRAME))
        change("off_policy_n_optimizer_steps", steps, "the project's 6 updates per 64 transitions")
        change("off_policy_train_batch_size", 128, "train.batch_size")
    change("evaluation", False, "scored afterwards on the project's 500 test layouts")
    change("render", False, "no video")
    change("loggers", ["csv"], "no wandb")
    change("create_json", False, "the result is result.json")
    change("save_folder", str(out), "--out")
    change("checkpoint_interval", args.checkpoint_every * batch, "--resume (--checkpoint-every batches)")
    change("checkpoint_at_end", True, "the scored policy")
    change("keep_checkpoints_num", 2, "a checkpoint holds the 1,000,000-frame replay buffer (1.5 GB); BenchMARL deletes the oldest before it writes the next")
    if restore:
        cfg.restore_file = restore
    model = MlpConfig.get_from_yaml()
    model.num_cells = [WIDTH, WIDTH]
    changed["model.num_cells"] = {"value": [WIDTH, WIDTH], "why": "Table 2: 128 units"}
    task_config = {"set": parse_set(args.set)} if args.set else {}
    exp = Experiment(
        task=UavMarlTask(config=task_config),
        algorithm_config=algorithm_config(args.algo),
        model_config=model,
        critic_model_config=model,
        seed=args.seed,
        config=cfg,
        callbacks=[PartProgress(out)],
    )
    return exp, changed


def latest_checkpoint(out: pathlib.Path) -> str | None:
    found = sorted(out.glob("**/checkpoints/checkpoint_*.pt"), key=lambda p: int(p.stem.split("_")[-1]))
    return str(found[-1]) if found else None


def greedy_policy(exp):
    """`uav_marl.evaluate`'s policy: BenchMARL's collection policy with deterministic actions."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    policy = exp.policy

    def act(obs: np.ndarray, env) -> np.ndarray:
        e, n = obs.shape[:2]
        td = TensorDict(
            {
                GROUP: TensorDict({"observation": torch.from_numpy(obs)}, batch_size=(e, n)),
                "state": torch.from_numpy(env.state()),
            },
            batch_size=(e,),
        )
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = policy(td)
        action = out.get((GROUP, "action"))
        if action.dim() == 3:  # one-hot actions
            action = action.argmax(-1)
        return action.cpu().numpy().astype(np.int64)

    return act


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", choices=ALGORITHMS, required=True)
    ap.add_argument("--seed", type=int, default=0, help="training seed, and the test layouts' seed")
    ap.add_argument("--episodes", type=int, default=50_000, help="the budget in episodes (frames = episodes x 35)")
    ap.add_argument("--frames", type=int, help="a frame budget instead (smoke runs)")
    ap.add_argument("--checkpoint-every", type=int, default=20, help="collection batches between checkpoints")
    ap.add_argument("--eval-episodes", type=int, default=500)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config keys, as the CLI's --set")
    ap.add_argument("--threads", type=int, help="torch's intra-op threads (default: torch's own; 1 when the cores are shared)")
    ap.add_argument("--out", type=pathlib.Path, required=True)
    ap.add_argument("--resume", action="store_true", help="go on from the last checkpoint in --out")
    args = ap.parse_args()
    if not algorithm_config(args.algo).supports_discrete_actions():
        # BenchMARL 1.5's MADDPG: its deterministic policies need continuous actions.
        sys.exit(f"BenchMARL's {args.algo} takes continuous actions only; this task's 5 actions are discrete")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    restore = latest_checkpoint(args.out) if args.resume else None
    if restore is not None:
        close_interrupted_part(args.out)
    if args.resume and restore is None:
        print(f"note: no checkpoint in {args.out}; starting afresh", file=sys.stderr)
    exp, changed = experiment(args, args.out, restore)
    start = time.time()
    exp.run()
    wall = time.time() - start
    metrics, episodes = uav_marl.evaluate(greedy_policy(exp), seed=args.seed, episodes=args.eval_episodes, set=parse_set(args.set), return_episodes=True)
    import benchmarl
    import torchrl

    version = getattr(benchmarl, "__version__", "?")
    result = write_result(
        args.out,
        {
            "reference": f"BenchMARL {version} {args.algo}",
            "versions": {"benchmarl": version, "torchrl": torchrl.__version__, "torch": torch.__version__},
            "torch_threads": torch.get_num_threads(),
            "seed": args.seed,
            "set": parse_set(args.set),
            "iterations": exp.n_iters_performed,
            "changed_from_defaults": changed,
            "test": metrics,
        },
        episodes,
        resumed=restore is not None,
        frames=exp.total_frames,
        wall_s=wall,
    )
    print(json.dumps({"algo": args.algo, "seed": args.seed, "frames": result["frames"], "wall_s": result["wall_s"], **metrics}))


if __name__ == "__main__":
    main()
