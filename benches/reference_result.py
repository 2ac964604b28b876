"""The result files that the reference-run scripts (`reference_runs.py`, `epymarl_runs.py`) share.

`OUT/parts.json` lists each part of a run (a fresh start, then one per `--resume`) with the frames
it reached and its wall time; `OUT/part_running.json` is the part under way (kept current while it
trains), moved into `parts.json` as an interrupted part when a killed run is resumed; `OUT/result.json` is one run's record: the command, versions,
settings changed from the reference's defaults and why, wall time over all parts, and the test
metrics of `uav_marl.evaluate`; `OUT/test_episodes.csv` has its per-episode rows (what
`reference_table.py` turns into a marl-eval file).
"""

from __future__ import annotations

import json
import pathlib
import platform
import sys


EPISODE_COLUMNS = ("completed", "crashes", "energy_j", "steps", "return")


def write_result(
    out: pathlib.Path, result: dict, episodes, *, resumed: bool, frames: int, wall_s: float, trained: bool = True
) -> dict:
    """Adds this part to `OUT/parts.json` (kept only when `resumed`; no part when it only scored,
    `trained` false), sums the parts' wall times
    into `result["wall_s"]`, writes `OUT/result.json` and the test episodes' rows `[episodes, 5]`
    (`EPISODE_COLUMNS`, as `uav_marl.evaluate(..., return_episodes=True)` gives them) to
    `OUT/test_episodes.csv`, and returns the result."""
    parts_file = out / "parts.json"
    parts = json.loads(parts_file.read_text()) if resumed and parts_file.exists() else []
    if trained:
        parts.append({"frames": frames, "wall_s": round(wall_s, 1)})
    parts_file.write_text(json.dumps(parts))
    (out / RUNNING).unlink(missing_ok=True)
    command = " ".join(sys.argv)
    result = {"command": command, **result, "python": platform.python_version()}
    earlier = out / "result.json"
    if not trained and earlier.is_file():
        # A run scored again keeps the command that trained it.
        result["command"] = json.loads(earlier.read_text()).get("command", command)
        result["scored_by"] = command
    result["frames"] = frames
    result["wall_s"] = round(sum(p["wall_s"] for p in parts), 1)
    result["parts"] = parts
    (out / "result.json").write_text(json.dumps(result, indent=1))
    lines = [",".join(EPISODE_COLUMNS)] + [",".join(f"{v:g}" for v in row) for row in episodes]
    (out / "test_episodes.csv").write_text("\n".join(lines) + "\n")
    return result


RUNNING = "part_running.json"


def note_running_part(out: pathlib.Path, frames: int, wall_s: float) -> None:
    """Records the part under way (frames reached, wall time so far) in `OUT/part_running.json`,
    so that a run killed before its end still counts the time it spent."""
    (out / RUNNING).write_text(json.dumps({"frames": frames, "wall_s": round(wall_s, 1)}))


def close_interrupted_part(out: pathlib.Path) -> None:
    """Moves a killed part's `OUT/part_running.json` into `OUT/parts.json`, marked interrupted
    (its work after the last checkpoint is lost, its wall time was spent); called on `--resume`."""
    running = out / RUNNING
    if not running.is_file():
        return
    parts_file = out / "parts.json"
    parts = json.loads(parts_file.read_text()) if parts_file.exists() else []
    parts.append({**json.loads(running.read_text()), "interrupted": True})
    parts_file.write_text(json.dumps(parts))
    running.unlink()


def parse_set(pairs: list[str]) -> dict | None:
    """`--set KEY=VALUE` arguments as the dict `uav_marl.VecEnv(set=...)` takes (None when empty);
    a pair without `=` is an error naming it."""
    bad = [p for p in pairs if "=" not in p]
    if bad:
        raise SystemExit(f"--set takes KEY=VALUE, not {bad[0]!r}")
    return dict(p.split("=", 1) for p in pairs) or None
