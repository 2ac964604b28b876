"""VecEnv against the Rust library: the same numbers step for step, the same layouts, the same
test split and metrics, the same config handling and errors."""

import numpy as np
import pytest

import uav_marl
from uav_marl import _core


def random_actions(t, e, n, seed=1):
    return np.random.default_rng(seed).integers(0, 5, size=(t, e, n))


def rollout(env, actions, keep=True):
    """Steps `env` through `actions` `[T, E, N]`, stacking what each step returns: the arrays
    themselves (`keep`), or copies, releasing each step's arrays so their memory is reused."""
    out = {k: [] for k in ("obs", "reward", "terminated", "truncated", "final_obs", "completed", "return", "r_l")}
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        for k, v in (("obs", obs), ("reward", reward), ("terminated", terminated), ("truncated", truncated)):
            out[k].append(v if keep else v.copy())
        for k in ("final_obs", "completed", "return", "r_l"):
            out[k].append(info[k] if keep else info[k].copy())
        del obs, reward, info
    return {k: np.stack(v) for k, v in out.items()}


@pytest.mark.parametrize(
    "split,settings",
    [("train", None), ("test", None), ("train", {"scenario.uavs": 5, "scenario.tasks": 4, "scenario.obstacles": 2})],
)
def test_rollout_matches_rust_batched_env_step_for_step(split, settings):
    # 100 steps of 16 environments: every environment ends and auto-resets at least twice.
    env = uav_marl.VecEnv(num_envs=16, seed=3, split=split, set=settings)
    actions = random_actions(100, 16, env.num_uavs)
    obs0 = env.reset()
    got = rollout(env, actions)
    ref = _core.reference_rollout(actions, set=settings, seed=3, split=split, engine="fused")
    # With each step's arrays released, their memory serves later steps: the same numbers.
    again = uav_marl.VecEnv(num_envs=16, seed=3, split=split, set=settings)
    again.reset()
    recycled = rollout(again, actions, keep=False)
    for k in got:
        np.testing.assert_array_equal(recycled[k], got[k])
    np.testing.assert_array_equal(obs0, ref["obs0"])
    np.testing.assert_array_equal(got["obs"], ref["obs"])
    np.testing.assert_array_equal(got["final_obs"], ref["next_obs"])
    np.testing.assert_array_equal(got["reward"], ref["reward"])
    np.testing.assert_array_equal(got["r_l"], ref["terms"][..., 1])
    done = ref["done"] != 0
    np.testing.assert_array_equal(got["terminated"], ref["terminated"] != 0)
    np.testing.assert_array_equal(got["truncated"], done & (ref["terminated"] == 0))
    assert done.sum() >= 32, "the rollout must cross episode ends"
    np.testing.assert_array_equal(got["completed"][done], ref["episode"][..., 0][done])
    np.testing.assert_array_equal(got["return"][done], ref["episode"][..., 4][done])
    assert np.isnan(got["completed"][~done]).all()
    # burn's tensor-op reference engine agrees within float tolerance over the first episode.
    tensor = _core.reference_rollout(actions[:20], set=settings, seed=3, split=split, engine="tensor")
    np.testing.assert_allclose(got["obs"][:20], tensor["obs"], atol=1e-4)
    np.testing.assert_allclose(got["reward"][:20], tensor["reward"], rtol=1e-4, atol=1e-4)


def test_same_seed_same_numbers_and_reset_seed_rebuilds():
    a, b = uav_marl.VecEnv(num_envs=4, seed=7), uav_marl.VecEnv(num_envs=4, seed=7)
    actions = random_actions(40, 4, 3)
    a.reset(), b.reset()
    ra, rb = rollout(a, actions), rollout(b, actions)
    for k in ra:
        np.testing.assert_array_equal(ra[k], rb[k])
    other = uav_marl.VecEnv(num_envs=4, seed=8).reset()
    assert not np.array_equal(other, uav_marl.VecEnv(num_envs=4, seed=7).reset())
    np.testing.assert_array_equal(a.reset(seed=8), other)
    # A second plain reset moves every environment on to its next layout.
    first = a.reset(seed=8)
    assert not np.array_equal(a.reset(), first)


def test_arrays_are_not_overwritten_by_the_next_step():
    env = uav_marl.VecEnv(num_envs=8, seed=0)
    obs = env.reset()
    kept = obs.copy()
    o1, r1, _, _, i1 = env.step(np.zeros((8, 3), np.int64))
    copies = o1.copy(), r1.copy(), i1["final_obs"].copy()
    for t in range(40):  # more steps than buffers kept for reuse, arrays released each step
        env.step(np.full((8, 3), t % 5))
    np.testing.assert_array_equal(obs, kept)
    for now, then in zip((o1, r1, i1["final_obs"]), copies):
        np.testing.assert_array_equal(now, then)
    assert not np.shares_memory(obs, o1) and not np.shares_memory(o1, i1["final_obs"])


def test_no_auto_reset_needs_an_explicit_masked_reset():
    auto = uav_marl.VecEnv(num_envs=4, seed=2)
    manual = uav_marl.VecEnv(num_envs=4, seed=2, auto_reset=False)
    auto.reset(), manual.reset()
    hover = np.full((4, 3), 4)
    for t in range(35):
        obs_a, _, term_a, trunc_a, info_a = auto.step(hover)
        obs_m, _, term_m, trunc_m, info_m = manual.step(hover)
        np.testing.assert_array_equal(info_a["final_obs"], info_m["final_obs"])
        ended = term_m | trunc_m
        # Without auto-reset an ended environment shows its final observation.
        np.testing.assert_array_equal(obs_m[ended], info_m["final_obs"][ended])
        if ended.any():
            with pytest.raises(ValueError, match="reset\\(mask=...\\)"):
                manual.step(hover)
            np.testing.assert_array_equal(manual.reset(mask=ended), obs_a)
    assert t == 34 and ended.all(), "hovering UAVs reach the step limit"


def test_test_split_reproduces_eval_oracle():
    ours = uav_marl.evaluate(uav_marl.oracle_policy, seed=0, episodes=120)
    cli = _core.reference_eval_oracle(seed=0, episodes=120)
    assert ours == cli
    assert ours["episodes"] == 120 and ours["completion_rate"] >= 0.97


def test_test_split_reproduces_eval_local_oracle():
    large = {"scenario": {"uavs": 10, "tasks": 10, "obstacles": 4}, "arena": {"size_m": 2000.0}}
    ours = uav_marl.evaluate(uav_marl.local_oracle_policy, seed=0, episodes=60, config=large)
    cli = _core.reference_eval_oracle(seed=0, episodes=60, config=large, local=True)
    assert ours == cli
    oracle = _core.reference_eval_oracle(seed=0, episodes=60, config=large)
    assert ours["completion_rate"] < oracle["completion_rate"], (ours, oracle)


def test_state_oracle_and_render():
    env = uav_marl.VecEnv(num_envs=3, seed=0, render_mode="rgb_array")
    obs = env.reset()
    np.testing.assert_array_equal(env.state("observations"), obs.reshape(3, -1))
    ent = env.state("entities")
    assert ent.shape == (3, 6 * 3 + 3 * 3 + 3 * 1 + 3)
    # The entity state holds each UAV's own first 6 observation values.
    np.testing.assert_array_equal(ent[:, :18], obs[:, :, :6].reshape(3, 18))
    assert env.state().shape == (3, env.state_dim)
    actions = env.oracle_actions()
    assert actions.shape == (3, 3) and actions.dtype == np.int64 and ((actions >= 0) & (actions < 5)).all()
    for _ in range(5):
        env.step(env.oracle_actions())
    img = env.render(size=200)
    assert img.shape == (200, 200, 3) and img.dtype == np.uint8
    assert (img < 250).any() and (img == 255).any(), "a drawing on a white background"
    with pytest.raises(ValueError, match="render_mode"):
        uav_marl.VecEnv().render()


@pytest.mark.parametrize(
    "actions,error,message",
    [
        (np.full((2, 3), 5), ValueError, "out of range"),
        (np.full((2, 3), -1), ValueError, "out of range"),
        (np.zeros((2, 4), np.int64), ValueError, "shape \\(2, 3\\)"),
        (np.zeros(6, np.int64), ValueError, "shape \\(2, 3\\)"),
        (np.zeros((2, 3), np.float32), TypeError, "integers"),
        ([["a", "b", "c"]] * 2, TypeError, "integers"),
    ],
)
def test_bad_actions_raise(actions, error, message):
    env = uav_marl.VecEnv(num_envs=2)
    env.reset()
    with pytest.raises(error, match=message):
        env.step(actions)
    env.step(np.zeros((2, 3), np.int32))  # and the batch is still usable


def test_bad_configs_raise_the_clis_messages(tmp_path):
    with pytest.raises(ValueError, match="unknown config key 'scenario.uavz'"):
        uav_marl.VecEnv(set={"scenario.uavz": 5})
    with pytest.raises(ValueError, match="scenario.uavs"):
        uav_marl.VecEnv(set={"scenario.uavs": 0})
    with pytest.raises(ValueError, match="bad value"):
        uav_marl.VecEnv(set={"scenario.uavs": "many"})
    with pytest.raises(ValueError, match="cannot read config file"):
        uav_marl.VecEnv(config=tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nuavs = 3\nfoo = 1\n")
    with pytest.raises(ValueError, match="foo"):
        uav_marl.VecEnv(config=bad)
    with pytest.raises(ValueError, match="unknown field"):
        uav_marl.VecEnv(config={"scenario": {"uavz": 3}})
    with pytest.raises(ValueError, match="split"):
        uav_marl.VecEnv(split="valid")
    with pytest.raises(ValueError, match="at least 1"):
        uav_marl.VecEnv(num_envs=0)
    env = uav_marl.VecEnv(num_envs=2)
    with pytest.raises(ValueError, match="shape \\(2,\\)"):
        env.reset(mask=np.ones(3, bool))
    with pytest.raises(ValueError, match="not both"):
        env.reset(seed=1, mask=np.ones(2, bool))


def test_config_sources_agree(tmp_path):
    path = tmp_path / "five.toml"
    path.write_text(uav_marl.PAPER_CONFIG_TOML.replace("uavs = 3", "uavs = 5", 1))
    from_file = uav_marl.VecEnv(config=path, num_envs=2, seed=4)
    from_set = uav_marl.VecEnv(set={"scenario.uavs": 5}, num_envs=2, seed=4)
    from_text = uav_marl.VecEnv(set={"scenario.uavs": "5"}, num_envs=2, seed=4)
    assert from_file.num_uavs == from_set.num_uavs == from_text.num_uavs == 5
    first = from_set.reset()
    np.testing.assert_array_equal(from_file.reset(), first)
    np.testing.assert_array_equal(from_text.reset(), first)
    assert "uavs = 5" in from_set.config_toml
