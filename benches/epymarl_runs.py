#!/usr/bin/env python3
"""EPyMARL's reference implementations trained on uav-marl's task model, scored as `uav-marl eval`.

    git clone https://github.com/uoe-agents/epymarl && git -C epymarl checkout cbc38c09588064eab978501d0f12c2cf58fa7fc2
    pip install sacred pyyaml "setuptools<81"   # EPyMARL's requirements beside torch and gymnasium
    python benches/epymarl_runs.py --epymarl ./epymarl --algo coma --seed 0 --out runs/ref/epymarl_coma_0
    python benches/epymarl_runs.py --epymarl ./epymarl --algo coma --seed 0 --out runs/ref/epymarl_coma_0 --resume

EPyMARL (uoe-agents/epymarl, Papoudakis et al. 2021) is not on a package registry: this script
takes the path of a checkout (the commit above is the one these runs used; another commit runs
with a warning) and runs that checkout's own `src/main.py`, unchanged, on the Gymnasium entry
point `uav_marl:uav_marl/UavMarl-v0` through its `gymma` wrapper. Nothing of EPyMARL's code is
copied here.

Each run trains with EPyMARL's `config/algs/ALGO.yaml` and `default.yaml`, changed only where the
project's budget and Table 2 need it (each change is recorded with its reason in
`OUT/result.json`): `--episodes` (50,000) episodes of 35 steps as `t_max`, hidden width 128, the
35-step limit, no CUDA, models saved for scoring and `--resume`. The policy scored is the last
model EPyMARL saved (every `--save-every` frames, its time step recorded), loaded into EPyMARL's
own agent class and run greedily by `uav_marl.evaluate` on the 500 held-out test layouts of
`--seed` with eval's metric definitions. With `--resume` a run goes on from its last saved model,
also to a larger `--episodes` than before, or only scores it again when the run had finished
its budget; `--score-only` scores the last saved model without training. EPyMARL reloads the
agent, the critic or mixer and the optimizers; its COMA copies the target critic from the
critic on load, and its reward statistics and an off-policy replay buffer start afresh. A
part killed before it finished adds no wall time to `parts.json`.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pathlib
import subprocess
import sys
import time
from importlib import metadata
from types import SimpleNamespace

import numpy as np
import torch
import yaml

import uav_marl

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from reference_result import parse_set, write_result  # noqa: E402

PINNED = "cbc38c09588064eab978501d0f12c2cf58fa7fc2"
ENV_KEY = "uav_marl:uav_marl/UavMarl-v0"
# Algorithms whose agents are the shared `rnn` agent of EPyMARL's basic controller.
ALGORITHMS = ("coma", "vdn", "qmix", "iql", "mappo", "ippo", "maa2c", "ia2c")
WIDTH = 128
HORIZON = 35


def checkout_commit(root: pathlib.Path) -> str:
    """The commit of the EPyMARL checkout at `root` ("unknown" without git); a folder without
    `src/main.py` is refused."""
    if not (root / "src" / "main.py").is_file():
        raise SystemExit(f"{root} is not an EPyMARL checkout (no src/main.py)")
    try:
        return subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def settings(args) -> dict:
    """EPyMARL settings this run changes from the checkout's defaults, each with its reason."""
    changed = {
        "env_args.key": (ENV_KEY, "uav-marl's task model (the Python package's Gymnasium entry point)"),
        "env_args.time_limit": (HORIZON, "the paper's 35-step episodes"),
        "t_max": (args.episodes * HORIZON, f"{args.episodes} episodes of at most 35 steps (the project's budget)"),
        "hidden_dim": (WIDTH, "Table 2: 128 units"),
        "use_cuda": (False, "no GPU"),
        "save_model": (True, "the scored policy, and --resume"),
        "save_model_interval": (args.save_every, "--save-every"),
        "test_nepisode": (10, "scored afterwards on the project's 500 test layouts"),
        "local_results_path": (str((args.out / "epymarl").resolve()), "--out"),
    }
    if args.set:
        changed["env_args.set"] = (parse_set(args.set), "--set")
    return {k: {"value": v, "why": why} for k, (v, why) in changed.items()}


def merged_config(root: pathlib.Path, algo: str, changed: dict) -> dict:
    """EPyMARL's configuration as its `main.py` builds it: `default.yaml`, then `envs/gymma.yaml`,
    then `algs/ALGO.yaml`, then this run's changes (for rebuilding the agent to score)."""

    def load(*parts):
        with open(root.joinpath("src", "config", *parts)) as f:
            return yaml.safe_load(f)

    def update(d, u):
        for k, v in u.items():
            d[k] = update(d.get(k, {}), v) if isinstance(v, dict) else v
        return d

    cfg = update(update(load("default.yaml"), load("envs", "gymma.yaml")), load("algs", f"{algo}.yaml"))
    for key, entry in changed.items():
        node = cfg
        *path, last = key.split(".")
        for p in path:
            node = node.setdefault(p, {})
        node[last] = entry["value"]
    return cfg


def model_dirs(out: pathlib.Path) -> list[pathlib.Path]:
    """Saved models under `OUT/epymarl/models/<token>/<t_env>`, oldest first (the token holds the
    task's key, whose `/` nests it one folder deeper; a resumed run saves under a new token)."""
    found = [p.parent for p in (out / "epymarl" / "models").rglob("agent.th") if p.parent.name.isdigit()]
    return sorted(found, key=lambda p: int(p.name))


def train(root: pathlib.Path, args, changed: dict, resume_from: pathlib.Path | None) -> None:
    """Runs the checkout's `src/main.py` with this run's settings (its output to OUT/epymarl.log)."""
    overrides = []
    for key, entry in changed.items():
        value = entry["value"]
        overrides.append(f"{key}={value if isinstance(value, str) else repr(value)}")  # sacred reads Python literals
    overrides += [f"seed={args.seed}"]
    if resume_from is not None:
        overrides.append(f"checkpoint_path={resume_from.parent.resolve()}")
    cmd = [sys.executable, "src/main.py", f"--config={args.algo}", "--env-config=gymma", "with", *overrides]
    print("running:", " ".join(cmd), f"(in {root}, log in {args.out / 'epymarl.log'})", file=sys.stderr)
    env = dict(os.environ)
    if importlib.util.find_spec("smaclite") is None:
        # EPyMARL's envs/__init__.py imports smaclite (a git-only package) even for gymma
        # tasks; an empty stand-in module satisfies that import, and nothing else uses it.
        stand_in = args.out / "stand_in"
        stand_in.mkdir(exist_ok=True)
        (stand_in / "smaclite.py").write_text('"""Empty stand-in: EPyMARL imports smaclite; gymma tasks never use it."""\n')
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(stand_in.resolve()), env.get("PYTHONPATH")]))
    with open(args.out / "epymarl.log", "a") as log:
        done = subprocess.run(cmd, cwd=root, stdout=log, stderr=subprocess.STDOUT, env=env)
    if done.returncode != 0:
        raise SystemExit(f"EPyMARL exited with status {done.returncode}; see {args.out / 'epymarl.log'}")


def greedy_policy(root: pathlib.Path, cfg: dict, model: pathlib.Path, n_agents: int, obs_dim: int):
    """`uav_marl.evaluate`'s policy: EPyMARL's agent of `cfg` with the weights in `model`, fed as
    its basic controller feeds it (observation, last action one-hot if `obs_last_action`, agent
    id one-hot if `obs_agent_id`), its recurrent state reset where an episode starts (the
    observation's step value is 0), acting greedily (argmax of its logits or Q-values)."""
    sys.path.insert(0, str(root / "src"))
    from modules.agents import REGISTRY as agents  # EPyMARL's own agent classes

    n_actions = 5
    input_dim = obs_dim + (n_actions if cfg["obs_last_action"] else 0) + (n_agents if cfg["obs_agent_id"] else 0)
    agent_args = SimpleNamespace(**{**cfg, "n_actions": n_actions, "n_agents": n_agents})
    agent = agents[cfg["agent"]](input_dim, agent_args)
    agent.load_state_dict(torch.load(model / "agent.th", map_location="cpu"))
    agent.eval()
    state = {"h": None, "last": None}

    def act(obs: np.ndarray, env) -> np.ndarray:
        e = obs.shape[0]
        x = torch.from_numpy(obs).float()
        if state["h"] is None:
            state["h"] = agent.init_hidden().expand(e * n_agents, -1).clone()
            state["last"] = torch.zeros(e, n_agents, n_actions)
        start = torch.from_numpy(obs[:, 0, -1] == 0.0)  # step / T = 0: a fresh episode
        rows = start.repeat_interleave(n_agents)
        state["h"][rows] = 0.0
        state["last"][start] = 0.0
        parts = [x]
        if cfg["obs_last_action"]:
            parts.append(state["last"])
        if cfg["obs_agent_id"]:
            parts.append(torch.eye(n_agents).expand(e, -1, -1))
        inputs = torch.cat(parts, dim=2).reshape(e * n_agents, -1)
        with torch.no_grad():
            out, state["h"] = agent(inputs, state["h"])
        a = out.reshape(e, n_agents, n_actions).argmax(-1)
        state["last"] = torch.nn.functional.one_hot(a, n_actions).float()
        return a.numpy().astype(np.int64)

    return act


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epymarl", type=pathlib.Path, required=True, help="path of an EPyMARL checkout")
    ap.add_argument("--algo", choices=ALGORITHMS, required=True)
    ap.add_argument("--seed", type=int, default=0, help="training seed, and the test layouts' seed")
    ap.add_argument("--episodes", type=int, default=50_000, help="the budget in episodes (t_max = episodes x 35)")
    ap.add_argument("--save-every", type=int, default=35_000, help="frames between saved models (the last one is scored)")
    ap.add_argument("--eval-episodes", type=int, default=500)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config keys, as the CLI's --set")
    ap.add_argument("--out", type=pathlib.Path, required=True)
    ap.add_argument("--resume", action="store_true", help="go on from the last saved model in --out")
    ap.add_argument("--score-only", action="store_true", help="score the last saved model in --out, no training")
    args = ap.parse_args()
    root = args.epymarl.resolve()
    commit = checkout_commit(root)
    if commit != PINNED:
        print(f"warning: EPyMARL checkout at {commit}, not the pinned {PINNED}", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    previous = model_dirs(args.out)
    if previous and not (args.resume or args.score_only):
        raise SystemExit(f"{args.out} holds an earlier run's models: go on with --resume, score with --score-only, or use another --out")
    resume_from = previous[-1] if args.resume and previous else None
    if args.resume and resume_from is None:
        print(f"note: no saved model in {args.out}; starting afresh", file=sys.stderr)
    changed = settings(args)
    start = time.time()
    finished = args.out / "trained.json"  # written once EPyMARL has run to t_max
    done_t_max = json.loads(finished.read_text())["t_max"] if finished.is_file() else 0
    trains = not (args.score_only or (args.resume and done_t_max >= args.episodes * HORIZON))
    if trains:
        train(root, args, changed, resume_from)
        finished.write_text(json.dumps({"t_max": args.episodes * HORIZON}))
    wall = time.time() - start
    saved = model_dirs(args.out)
    if not saved:
        raise SystemExit(f"EPyMARL saved no model under {args.out / 'epymarl' / 'models'}")
    model = saved[-1]
    probe = uav_marl.VecEnv(None, num_envs=1, seed=args.seed, set=parse_set(args.set))
    cfg = merged_config(root, args.algo, changed)
    policy = greedy_policy(root, cfg, model, probe.num_uavs, probe.obs_dim)
    metrics, episodes = uav_marl.evaluate(policy, seed=args.seed, episodes=args.eval_episodes, set=parse_set(args.set), return_episodes=True)
    result = write_result(
        args.out,
        {
            "reference": f"EPyMARL {commit[:7]} {args.algo}",
            "versions": {"epymarl": commit, "torch": torch.__version__, "uav_marl": metadata.version("uav_marl")},
            "seed": args.seed,
            "set": parse_set(args.set),
            "scored_model": str(model),
            "changed_from_defaults": changed,
            "test": metrics,
        },
        episodes,
        resumed=resume_from is not None or args.score_only,
        trained=trains,
        frames=int(model.name),
        wall_s=wall,
    )
    print(json.dumps({"algo": args.algo, "seed": args.seed, "frames": result["frames"], "wall_s": result["wall_s"], **metrics}))


if __name__ == "__main__":
    main()
