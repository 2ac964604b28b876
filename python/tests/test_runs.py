"""A trained run from Python: `Policy.load` acts with the run's networks and scores exactly
what `uav-marl eval --checkpoint` scores; `load_metrics` reads the training log."""

import csv
import json

import numpy as np
import pytest
from conftest import ROOT, SMOKE, uav_marl_cli

import uav_marl


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "masac"
    uav_marl_cli("train", *SMOKE, "--eval-episodes", "10", "--episodes", "300", "--out", str(out))
    return out


def test_a_loaded_policy_scores_what_eval_scores(run):
    policy = uav_marl.Policy.load(run)
    assert (policy.algorithm, policy.num_uavs) == ("masac", 2)
    cli = json.loads(uav_marl_cli("eval", "--checkpoint", str(run), "--episodes", "200", "--seed", "0", "--json"))
    ours = uav_marl.evaluate(policy, seed=0, episodes=200)
    assert set(ours) <= set(cli), (ours, cli)
    for key, value in ours.items():
        assert value == cli[key], (key, value, cli[key])
    # Greedy actions are a function of the observations; sampled ones are drawn.
    obs = uav_marl.VecEnv(str(ROOT / "configs" / "smoke.toml"), num_envs=8, seed=3).reset()
    assert policy(obs).shape == (8, 2) and policy(obs).dtype == np.int64
    assert (policy(obs) == policy(obs)).all()
    # Sampled ones come from the seed's streams: the same seed draws the same actions.
    many = uav_marl.VecEnv(str(ROOT / "configs" / "smoke.toml"), num_envs=256, seed=3).reset()
    draws = [uav_marl.Policy.load(run, sample=True, seed=s)(many) for s in (5, 5, 6)]
    assert (draws[0] == draws[1]).all() and (draws[0] != draws[2]).any()
    assert (draws[0] != policy(many)).any()


def test_bad_inputs_are_refused(run, tmp_path):
    with pytest.raises(ValueError, match="not a run folder"):
        uav_marl.Policy.load(tmp_path)
    policy = uav_marl.Policy.load(run)
    with pytest.raises(ValueError, match="observations must be"):
        policy(np.zeros((4, 3, policy.obs_dim), np.float32))


def test_load_metrics_reads_the_log(run):
    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    log = uav_marl.load_metrics(run, as_frame=False)
    assert list(log) == list(rows[0])
    assert log["episodes"].tolist() == [int(r["episodes"]) for r in rows]
    np.testing.assert_array_equal(log["completion_rate"], [float(r["completion_rate"]) for r in rows])
    with pytest.raises(FileNotFoundError, match="no "):
        uav_marl.load_metrics(run / "nowhere")
