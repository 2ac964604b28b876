"""`uav_marl.train` runs the Rust trainer as `uav-marl train` does: the same run folder with the
same numbers; Ctrl-C stops it at a step boundary with a checkpoint and raises KeyboardInterrupt,
and the run goes on from there; bad arguments are refused with the CLI's reasons."""

import csv
import json
import subprocess
import sys
import textwrap
import time

import pytest
from conftest import ROOT, SMOKE, uav_marl_cli

import uav_marl

SMOKE_TOML = ROOT / "configs" / "smoke.toml"


def _log(run, drop=("seconds",)):
    """metrics.csv without its wall-clock columns."""
    with open(run / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(f)]


def test_train_writes_the_run_folder_the_cli_writes(tmp_path):
    cli_out, py_out = tmp_path / "cli", tmp_path / "py"
    args = ["--eval-episodes", "10", "--episodes", "300", "--seed", "1", "--render-at", "0"]
    printed = json.loads(uav_marl_cli("train", *SMOKE, *args, "--out", str(cli_out)))
    got = uav_marl.train(
        SMOKE_TOML,
        set={"train.log_every_episodes": 100},
        out=tmp_path / "py",
        seed=1,
        episodes=300,
        eval_episodes=10,
        render_at=[0],
        progress=False,
    )
    assert got == printed
    assert (py_out / "config.toml").read_text() == (cli_out / "config.toml").read_text()
    assert _log(py_out) == _log(cli_out) and len(_log(py_out)) == 3
    assert json.loads((py_out / "eval.json").read_text()) == printed
    assert (py_out / "eval_episodes.csv").read_text() == (cli_out / "eval_episodes.csv").read_text()
    same = {p.name for p in cli_out.iterdir() if "tfevents" not in p.name}
    assert {p.name for p in py_out.iterdir() if "tfevents" not in p.name} == same
    # The folder now holds a run: a second train into it is refused, as on the command line.
    with pytest.raises(ValueError, match="holds .*--overwrite"):
        uav_marl.train(SMOKE_TOML, out=py_out, episodes=300, progress=False)


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="algo 'sac'"):
        uav_marl.train(SMOKE_TOML, algo="sac", out=tmp_path / "a", progress=False)
    with pytest.raises(ValueError, match="backend 'cuda'"):
        uav_marl.train(SMOKE_TOML, backend="cuda", out=tmp_path / "b", progress=False)
    with pytest.raises(ValueError, match="masac.tau"):
        uav_marl.train(SMOKE_TOML, set={"masac.tau": -1}, out=tmp_path / "c", progress=False)
    with pytest.raises(ValueError, match="keeps its own config"):
        uav_marl.train(SMOKE_TOML, resume=tmp_path / "a", progress=False)
    with pytest.raises(ValueError, match="no such run folder"):
        uav_marl.train(resume=tmp_path / "nowhere", progress=False)
    assert not any(tmp_path.iterdir())


# A training that runs until it is stopped, then Python's own Ctrl-C handling once it returned.
_STOPPED = textwrap.dedent(
    """
    import signal, sys
    import uav_marl
    try:
        uav_marl.train(
            sys.argv[1], set={"train.log_every_episodes": 100}, out=sys.argv[2], episodes=1_000_000,
            eval_episodes=10, progress=False,
        )
    except KeyboardInterrupt as stop:
        print("stopped:", stop, flush=True)
    try:
        signal.raise_signal(signal.SIGINT)
    except KeyboardInterrupt:
        print("python's handler is back", flush=True)
    """
)


def test_ctrl_c_stops_at_a_checkpoint_and_the_run_goes_on(tmp_path):
    out = tmp_path / "run"
    child = subprocess.Popen(
        [sys.executable, "-c", _STOPPED, str(SMOKE_TOML), str(out)], stdout=subprocess.PIPE, text=True
    )
    deadline = time.time() + 120
    log = out / "metrics.csv"
    while not (log.is_file() and len(log.read_text().splitlines()) > 1) and child.poll() is None:
        assert time.time() < deadline, "no log row in 120 s"
        time.sleep(0.2)
    child.send_signal(2)  # SIGINT, as Ctrl-C sends it
    printed, _ = child.communicate(timeout=120)
    assert child.returncode == 0, printed
    assert "stopped: stopped by SIGINT at a step boundary" in printed, printed
    assert "python's handler is back" in printed, printed
    stopped_at = int(_log(out)[-1]["episodes"])
    assert (out / "checkpoint").is_dir() and not (out / "eval.json").exists()
    done = uav_marl.train(resume=out, episodes=stopped_at + 200, eval_episodes=10, progress=False)
    assert set(done) >= {"completion_rate", "crash_rate"}
    assert int(_log(out)[-1]["episodes"]) >= stopped_at + 200
