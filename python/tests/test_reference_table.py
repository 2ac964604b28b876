"""The reference-run files: what `benches/reference_result.py` writes and `benches/reference_table.py`
turns into a table and a marl-eval file, on a run folder made from the oracle's test episodes."""

import importlib.util
import json
import pathlib
import sys

import numpy as np

import uav_marl
from uav_marl.evaluate import oracle_policy

BENCHES = pathlib.Path(__file__).resolve().parents[2] / "benches"


def load(name: str):
    sys.path.insert(0, str(BENCHES))
    spec = importlib.util.spec_from_file_location(name, BENCHES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_run_folder_becomes_a_table_row_and_marl_eval_runs(tmp_path, monkeypatch, capsys):
    result_io, table = load("reference_result"), load("reference_table")
    metrics, episodes = uav_marl.evaluate(oracle_policy, seed=3, episodes=12, num_envs=4, return_episodes=True)
    run = tmp_path / "oracle_3"
    run.mkdir()
    info = {"reference": "Oracle", "seed": 3, "set": None, "test": metrics}
    # A first part, then a resumed one: the wall times add up.
    result_io.write_result(run, info, episodes, resumed=False, frames=700, wall_s=2.0)
    written = result_io.write_result(run, info, episodes, resumed=True, frames=1400, wall_s=3.0)
    assert written["wall_s"] == 5.0 and [p["frames"] for p in written["parts"]] == [700, 1400]
    out = tmp_path / "refs.json"
    monkeypatch.setattr(sys, "argv", ["reference_table.py", str(run), str(tmp_path / "missing"), "--out", str(out)])
    table.main()
    printed = capsys.readouterr()
    assert "| Oracle | 3 | 1,400 |" in printed.out and "missing has no result.json" in printed.err
    doc = json.loads(out.read_text())
    entry = doc["uav_marl"]["uavs3_tasks3_obstacles1"]["Oracle"]["run_3"]
    absolute = entry["absolute_metrics"]
    assert set(absolute) == {"return", "completion_rate", "crash_rate", "energy_j"}
    # Per episode: completion = completed / 3 tasks; the mean is the evaluation's.
    assert np.allclose(absolute["completion_rate"], episodes[:, 0] / 3, atol=1e-6)
    assert np.isclose(np.mean(absolute["completion_rate"]), metrics["completion_rate"], atol=1e-6)
    assert np.allclose(absolute["return"], episodes[:, 4], atol=1e-3)
    assert entry["step_0"]["step_count"] == 1400 // 35
    assert np.isclose(entry["step_0"]["crash_rate"][0], metrics["crash_rate"], atol=1e-6)
