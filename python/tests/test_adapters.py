"""Each adapter against its library's own checker, and a short BenchMARL experiment."""

import warnings

import numpy as np

import uav_marl

from conftest import need


def test_pettingzoo_parallel_api():
    test = need("pettingzoo.test")
    from uav_marl.pettingzoo import parallel_env

    env = parallel_env(seed=1)
    test.parallel_api_test(env, num_cycles=200)
    obs, _ = env.reset(seed=5)
    assert sorted(obs) == ["uav_0", "uav_1", "uav_2"]
    np.testing.assert_array_equal(obs["uav_1"], uav_marl.VecEnv(seed=5).reset()[0, 1])
    # All UAVs stay until the episode ends, then leave together.
    for t in range(35):
        _, _, term, trunc, _ = env.step({a: 4 for a in env.agents})
        assert len(term) == 3
    assert env.agents == [] and all(trunc.values())


def test_gymnasium_env_checker_and_gymma_form():
    gym = need("gymnasium")
    from gymnasium.utils.env_checker import check_env

    env = gym.make("uav_marl/UavMarl-v0", seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    # The one warning left is the gymma form's per-UAV reward list (EPyMARL's multi-agent envs
    # return lists; Gymnasium's checker expects a number).
    assert [str(w.message) for w in caught if "reward returned by `step()`" not in str(w.message)] == []
    assert env.unwrapped.n_agents == 3
    assert len(env.observation_space) == 3 and env.action_space[0].n == 5
    obs, _ = env.reset(seed=2)
    obs, rewards, terminated, truncated, info = env.step([4, 4, 4])
    assert len(obs) == 3 and isinstance(rewards, list) and len(rewards) == 3
    assert isinstance(terminated, bool) and isinstance(truncated, bool)
    assert env.unwrapped.state().shape == (env.unwrapped.state_size,)


def test_gymnasium_vector_entry_point():
    gym = need("gymnasium")
    envs = gym.make_vec("uav_marl/UavMarl-v0", num_envs=8, vectorization_mode="vector_entry_point", seed=3)
    obs, _ = envs.reset()
    assert obs.shape == (8, 3, envs.single_observation_space.shape[1])
    np.testing.assert_array_equal(obs, uav_marl.VecEnv(num_envs=8, seed=3).reset())
    # Seeded, so that every run samples the same flights (unseeded, the result depended on the run).
    envs.action_space.seed(3)
    for _ in range(40):
        obs, rewards, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert envs.observation_space.contains(obs)
    assert rewards.shape == (8, 3) and "final_obs" in info
    assert envs.single_action_space.contains(np.zeros(3, np.int64))
    assert envs.single_observation_space.contains(obs[0])


def test_torchrl_env_specs():
    need("torchrl")
    from torchrl.envs.utils import check_env_specs

    from uav_marl.torchrl import UavMarlEnv

    env = UavMarlEnv(num_envs=4, seed=0)
    check_env_specs(env, seed=0)
    td = env.rollout(80, break_when_any_done=False)
    assert td.batch_size == (4, 80)
    assert td["uav", "observation"].shape == (4, 80, 3, env._env.obs_dim)
    assert td["next", "uav", "reward"].shape == (4, 80, 3, 1)
    term, trunc = td["next", "terminated"], td["next", "truncated"]
    assert trunc.any(), "hovering or random UAVs meet the step limit within 80 steps"
    assert not (term & trunc).any()
    np.testing.assert_array_equal(td["next", "done"].numpy(), (term | trunc).numpy())


def test_benchmarl_experiment_runs_end_to_end(tmp_path):
    need("benchmarl")
    from benchmarl.algorithms import MasacConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    from uav_marl.benchmarl import UavMarlTask

    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_frames = 4_000
    cfg.off_policy_collected_frames_per_batch = 1_000
    cfg.off_policy_n_envs_per_worker = 20
    cfg.off_policy_n_optimizer_steps = 20
    cfg.off_policy_train_batch_size = 128
    cfg.off_policy_memory_size = 10_000
    cfg.evaluation = False
    cfg.loggers = []
    cfg.create_json = False
    cfg.checkpoint_interval = 0
    cfg.checkpoint_at_end = False
    cfg.save_folder = str(tmp_path)
    cfg.render = False
    exp = Experiment(
        task=UavMarlTask(config={"set": {"train.critic_state": "observations"}}),
        algorithm_config=MasacConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    exp.run()
    assert exp.total_frames >= 4_000
    assert exp.n_iters_performed == 4
