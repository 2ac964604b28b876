"""`uav-marl export RUN --onnx FILE`: ONNX Runtime runs an exported policy of a short training
(MA-SAC's per-UAV, shared and entity-attention actors, the last with the claims too, MAPPO's attention
actor with the task relations and with the claims, VDN's Q networks) and takes `uav-marl eval`'s greedy actions on 200 test episodes
(its logits within 1e-5 of the Rust network's at every step); the metadata names what the input must be; a damaged file and
mismatched inputs are refused by the runtime."""

import json
import tomllib

import numpy as np
import pytest
from conftest import SMOKE, need, uav_marl_cli

import uav_marl


VARIANTS = {
    "masac": [],
    "masac-shared": ["--set", "train.share_params=true"],
    "masac-attention": ["--set", "masac.actor=attention"],
    "masac-claims": ["--set", "masac.actor=attention", "--set", "masac.task_relations=true",
                     "--set", "masac.task_claims=true"],
    "vdn": [],
    "mappo-relations": ["--set", "ppo.actor=attention", "--set", "ppo.task_relations=true",
                        "--set", "sensing.neighbour_state=true"],
    "mappo-claims": ["--set", "ppo.actor=attention", "--set", "ppo.task_relations=true",
                     "--set", "ppo.task_claims=true", "--set", "sensing.neighbour_state=true"],
}


@pytest.fixture(scope="module", params=list(VARIANTS))
def exported(request, tmp_path_factory):
    algo = request.param.partition("-")[0]
    out = tmp_path_factory.mktemp("runs") / request.param
    extra = VARIANTS[request.param]
    uav_marl_cli("train", *SMOKE, *extra, "--algo", algo, "--eval-episodes", "10", "--episodes", "300", "--out", str(out))
    onnx_file = out / "policy.onnx"
    printed = uav_marl_cli("export", str(out), "--onnx", str(onnx_file))
    assert "wrote" in printed and onnx_file.is_file()
    return out, onnx_file


def test_onnx_runtime_takes_eval_s_greedy_actions(exported):
    ort = need("onnxruntime")
    run, onnx_file = exported
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    policy = uav_marl.Policy.load(run)
    worst = [0.0]

    def onnx_policy(obs, env):
        logits, actions = session.run(["logits", "actions"], {"observations": obs})
        worst[0] = max(worst[0], float(np.abs(logits - policy.logits(obs)).max()))
        assert actions.dtype == np.int64 and actions.shape == obs.shape[:2]
        assert (actions == policy(obs)).all()
        return actions

    ours = uav_marl.evaluate(onnx_policy, seed=0, episodes=200, config=tomllib.loads(policy.config))
    cli = json.loads(uav_marl_cli("eval", "--checkpoint", str(run), "--episodes", "200", "--seed", "0", "--json"))
    for key, value in ours.items():
        assert value == cli[key], (key, value, cli[key])
    assert worst[0] <= 1e-5, worst[0]


def test_the_metadata_says_what_to_feed(exported):
    ort = need("onnxruntime")
    run, onnx_file = exported
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    meta = session.get_modelmeta().custom_metadata_map
    policy = uav_marl.Policy.load(run)
    assert meta["uav_marl.num_uavs"] == str(policy.num_uavs)
    assert meta["uav_marl.obs_dim"] == str(policy.obs_dim)
    assert meta["uav_marl.obs_layout_version"] == "1"
    assert meta["uav_marl.algorithm"] == policy.algorithm
    assert meta["uav_marl.config"] == (run / "config.toml").read_text()
    assert meta["uav_marl.config_hash"].startswith("xxh3:")
    assert int(meta["uav_marl.episodes"]) >= 300
    (inp,) = session.get_inputs()
    assert (inp.name, inp.type, inp.shape[1:]) == ("observations", "tensor(float)", [policy.num_uavs, policy.obs_dim])
    onnx = need("onnx")
    onnx.checker.check_model(onnx.load(str(onnx_file)), full_check=True)


def test_damaged_files_and_mismatched_inputs_are_refused(exported, tmp_path):
    ort = need("onnxruntime")
    run, onnx_file = exported
    data = onnx_file.read_bytes()
    damaged = tmp_path / "damaged.onnx"
    damaged.write_bytes(data[: len(data) // 2])
    with pytest.raises(Exception, match="(?i)protobuf|parse|load"):
        ort.InferenceSession(str(damaged), providers=["CPUExecutionProvider"])
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    policy = uav_marl.Policy.load(run)
    n, d = policy.num_uavs, policy.obs_dim
    for bad in (np.zeros((4, n + 1, d), np.float32), np.zeros((4, n, d - 1), np.float32), np.zeros((4, n, d))):
        with pytest.raises(Exception, match="(?i)invalid|dimension|type"):
            session.run(["actions"], {"observations": bad})
