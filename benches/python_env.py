#!/usr/bin/env python3
"""Environment throughput from Python: `uav_marl.VecEnv.step` with numpy actions beside the
fused kernel's own rate (the same build, no Python in its loop) and VMAS `simple_spread` (3
agents, discrete actions, CPU torch), at E = 1, 64, 1024, 4096, in one sitting.

    python benches/python_env.py [--seconds 2] [--envs 1 64 1024 4096] [--no-vmas] [--json out.json]

Each figure is the best of `--repeats` timed runs of about `--seconds` each (env-steps/s =
environments x steps / wall time), after a warm-up run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import uav_marl
from uav_marl import _core


def timed(step, e: int, seconds: float, repeats: int) -> float:
    """Best env-steps/s of `repeats` runs of `step()` lasting about `seconds` each."""
    step()
    t0 = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < 0.2 * seconds:
        step()
        k += 1
    per_step = (time.perf_counter() - t0) / max(k, 1)
    n = max(int(seconds / per_step), 5)
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        best = max(best, e * n / (time.perf_counter() - t0))
    return best


def uav_marl_step(e: int):
    env = uav_marl.VecEnv(num_envs=e, seed=0)
    env.reset()
    rng = np.random.default_rng(1)
    pool = [rng.integers(0, 5, size=(e, env.num_uavs)) for _ in range(64)]
    t = [0]

    def step():
        env.step(pool[t[0] % 64])
        t[0] += 1

    return step


def kernel_rate(e: int, seconds: float, repeats: int) -> float:
    probe = _core.kernel_steps_per_second(e, 64)
    steps = max(int(seconds * probe / e), 5)
    return max(_core.kernel_steps_per_second(e, steps) for _ in range(repeats))


def vmas_step(e: int):
    import torch
    import vmas

    torch.set_num_threads(os.cpu_count() or 1)
    env = vmas.make_env("simple_spread", num_envs=e, device="cpu", continuous_actions=False, seed=0, n_agents=3)
    env.reset()
    gen = torch.Generator().manual_seed(1)
    pool = [[torch.randint(0, 5, (e,), generator=gen) for _ in range(3)] for _ in range(64)]
    t = [0]

    def step():
        env.step(pool[t[0] % 64])
        t[0] += 1

    return step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--seconds", type=float, default=2.0, help="length of one timed run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-vmas", action="store_true", help="skip VMAS (not installed)")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    rows = []
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M')}")
    print("| E | kernel (Rust) | VecEnv.step (Python) | Python / kernel | VMAS simple_spread | VecEnv / VMAS |")
    print("|---:|---:|---:|---:|---:|---:|")
    for e in args.envs:
        kernel = kernel_rate(e, args.seconds, args.repeats)
        py = timed(uav_marl_step(e), e, args.seconds, args.repeats)
        vm = None if args.no_vmas else timed(vmas_step(e), e, args.seconds, args.repeats)
        rows.append({"envs": e, "kernel": kernel, "python": py, "vmas": vm})
        vm_text = "-" if vm is None else f"{vm:,.0f}"
        ratio = "-" if vm is None else f"{py / vm:.1f}x"
        print(f"| {e} | {kernel:,.0f} | {py:,.0f} | {py / kernel:.0%} | {vm_text} | {ratio} |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
