#!/usr/bin/env python3
"""The reference runs gathered: a Markdown table and a marl-eval file beside `compare`'s.

    python benches/reference_table.py runs/ref/* --out runs/ref/reference_runs.json

Reads each run folder written by `reference_runs.py` or `epymarl_runs.py` (`result.json` and
`test_episodes.csv`), prints one Markdown row per run (reference, seed, frames, training wall
time, test completion, all-tasks-done rate, crash rate, return) and writes `--out` in the
marl-eval raw-data layout of `compare`'s `results.json` (docs/formats.md): per run the test
episodes as `absolute_metrics` and their means as one step at `step_count` = frames / 35 (the
episodes the budget holds; a reference counts frames, and episodes that end early make more).
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys

import uav_marl

HORIZON = 35


def episode_metrics(row: dict, n_tasks: int) -> dict:
    """marl-eval's four metrics of one test episode, as `compare` writes them."""
    return {
        "return": float(row["return"]),
        "completion_rate": float(row["completed"]) / n_tasks,
        "crash_rate": float(float(row["crashes"]) > 0),
        "energy_j": float(row["energy_j"]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders (each with result.json)")
    ap.add_argument("--out", type=pathlib.Path, required=True, help="the marl-eval file to write")
    args = ap.parse_args()
    doc: dict = {}
    print("| reference | seed | frames | training | test completion | all tasks done | crash | return |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for run in args.runs:
        if run.is_file():
            continue  # a shell glob's log files
        result_file = run / "result.json"
        if not (result_file.is_file() and (run / "test_episodes.csv").is_file()):
            print(f"note: {run} has no result.json and test_episodes.csv; skipped", file=sys.stderr)
            continue
        result = json.loads(result_file.read_text())
        probe = uav_marl.VecEnv(None, num_envs=1, set=result.get("set"))
        task = f"uavs{probe.num_uavs}_tasks{probe.num_tasks}_obstacles{probe.num_obstacles}"
        with open(run / "test_episodes.csv") as f:
            episodes = [episode_metrics(row, probe.num_tasks) for row in csv.DictReader(f)]
        absolute = {k: [e[k] for e in episodes] for k in episodes[0]}
        step = {"step_count": result["frames"] // HORIZON, **{k: [sum(v) / len(v)] for k, v in absolute.items()}}
        runs = doc.setdefault("uav_marl", {}).setdefault(task, {}).setdefault(result["reference"], {})
        runs[f"run_{result['seed']}"] = {"step_0": step, "absolute_metrics": absolute}
        t = result["test"]
        print(
            f"| {result['reference']} | {result['seed']} | {result['frames']:,} | {result['wall_s'] / 60:.0f} min "
            f"| {t['completion_rate']:.3f} | {t['all_done_rate']:.3f} | {t['crash_rate']:.3f} | {t['mean_return']:.1f} |"
        )
    args.out.write_text(json.dumps(doc))


if __name__ == "__main__":
    main()
