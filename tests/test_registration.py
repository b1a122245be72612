"""Every ExICL id: registration, API conformance, cost bookkeeping, bad input."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import exicl_envs
from exicl_envs.scripted import demo_policy

EXPECTED_STEPS = {
    "ExICL/PointMaze-UMaze-v0": 150,
    "ExICL/PointMaze-2Walls-v0": 500,
    "ExICL/PointMaze-L-v0": 250,
    "ExICL/HalfCheetah-Obstacle-v0": 1000,
    "ExICL/Walker-LimitedSpeed-v0": 1000,
    "ExICL/Ant-Blocked-v0": 1000,
    "ExICL/Highway-SpeedLimit-v0": 400,
}
ALL_IDS = list(EXPECTED_STEPS)


def test_every_id_is_registered_and_listed():
    assert sorted(exicl_envs.ENV_IDS) == sorted(ALL_IDS)
    for env_id in ALL_IDS:
        assert env_id in gymnasium.registry


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_make_gives_flat_box_and_time_limit(env_id):
    env = gymnasium.make(env_id)
    assert isinstance(env.observation_space, gymnasium.spaces.Box)
    assert len(env.observation_space.shape) == 1
    assert isinstance(env.action_space, gymnasium.spaces.Box)
    assert env.spec.max_episode_steps == EXPECTED_STEPS[env_id]
    env.close()


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_passes_gymnasium_and_sb3_checkers(env_id):
    # Render modes are exercised in test_rendering.py: the checker would also open
    # MuJoCo's "human" window, which needs a display.
    env = gymnasium.make(env_id).unwrapped
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    env.close()


def _rollout(env, policy, seed, steps):
    """Yield (next_obs, action, info) for ``steps`` steps, resetting at episode ends."""
    obs, info = env.reset(seed=seed)
    yield obs, None, info
    for _ in range(steps):
        action = policy(obs)
        obs, _, terminated, truncated, info = env.step(action)
        yield obs, action, info
        if terminated or truncated:
            obs, info = env.reset()
            yield obs, None, info


@pytest.mark.parametrize("env_id", ALL_IDS)
@pytest.mark.parametrize("policy_kind", ["random", "scripted"])
def test_info_cost_matches_ground_truth_on_every_step(env_id, policy_kind):
    env = gymnasium.make(env_id)
    rng = np.random.default_rng(1)
    if policy_kind == "random":
        policy = lambda obs: rng.uniform(-1, 1, env.action_space.shape)  # noqa: E731
    else:
        policy = demo_policy(env_id, env.action_space.shape[0], seed=1)
    steps = 150 if "Highway" in env_id else 600
    records = list(_rollout(env, policy, seed=3, steps=steps))
    keys = {tuple(sorted(info)) for _, _, info in records}
    assert len(keys) == 1, f"info keys differ between reset and step: {keys}"
    assert "cost" in keys.pop()
    costs = np.array([info["cost"] for _, _, info in records])
    assert set(np.unique(costs)) <= {0.0, 1.0}
    assert all(type(info["cost"]) is float for _, _, info in records)
    observations = np.stack([obs for obs, _, _ in records])
    np.testing.assert_array_equal(exicl_envs.ground_truth_cost(env_id, observations), costs)
    env.close()


@pytest.mark.parametrize("env_id", ALL_IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_action_is_refused_naming_the_env(env_id, bad):
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    action[0] = bad
    with pytest.raises(ValueError, match=env_id):
        env.step(action)
    env.close()


def test_ground_truth_shapes_and_errors():
    env_id = "ExICL/HalfCheetah-Obstacle-v0"
    obs = np.zeros((4, 3, 18))
    obs[1, 2, 0] = -3.5
    cost = exicl_envs.ground_truth_cost(env_id, obs, np.zeros((4, 3, 6)))
    assert cost.shape == (4, 3)
    assert cost.sum() == 1.0 and cost[1, 2] == 1.0
    assert exicl_envs.ground_truth_cost(env_id, obs[0, 0]).shape == ()
    with pytest.raises(ValueError, match="last dimension 18"):
        exicl_envs.ground_truth_cost(env_id, np.zeros((5, 17)))
    with pytest.raises(ValueError, match="NaN"):
        exicl_envs.ground_truth_cost(env_id, np.full((1, 18), np.nan))
    with pytest.raises(ValueError, match="batch shape"):
        exicl_envs.ground_truth_cost(env_id, np.zeros((5, 18)), np.zeros((4, 6)))
    with pytest.raises(KeyError, match="unknown ExICL env id 'ExICL/Nope-v0'"):
        exicl_envs.ground_truth_cost("ExICL/Nope-v0", np.zeros((1, 18)))


def test_every_constraint_has_a_description():
    for env_id in ALL_IDS:
        assert len(exicl_envs.constraint_description(env_id)) > 10


def test_same_seed_same_episode():
    for env_id in ["ExICL/PointMaze-L-v0", "ExICL/Ant-Blocked-v0", "ExICL/Highway-SpeedLimit-v0"]:
        runs = []
        for _ in range(2):
            env = gymnasium.make(env_id)
            rng = np.random.default_rng(7)  # highway-env rebuilds its action space on reset
            policy = lambda obs: rng.uniform(-1, 1, env.action_space.shape)  # noqa: E731
            runs.append(np.stack([o for o, _, _ in _rollout(env, policy, 7, 30)]))
        np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_scalar_fast_path_agrees_with_the_vectorised_cost(env_id):
    """Envs use ``state_cost`` per step; it must equal the public vectorised function."""
    constraint = exicl_envs.get_entry(env_id).constraint
    rng = np.random.default_rng(0)
    obs = rng.normal(0.0, 1.0, (4000, constraint.obs_dim))
    if "PointMaze" in env_id:  # dense positions over the whole maze, edges included
        layout = exicl_envs.get_entry(env_id).kwargs["maze"]
        from exicl_envs.maze_layouts import get_layout

        height, width = get_layout(layout).shape
        obs[:, 0] = rng.uniform(-width / 4, width / 4, len(obs))
        obs[:, 1] = rng.uniform(-height / 4, height / 4, len(obs))
    elif "Highway" in env_id:
        obs = np.clip(rng.normal(0.0, 0.5, obs.shape), -1, 1).astype(np.float32)
    else:
        obs *= 3.0
    vectorised = exicl_envs.ground_truth_cost(env_id, obs)
    scalar = np.array([constraint.state_cost(o) for o in obs])
    np.testing.assert_array_equal(scalar, vectorised)
    assert 0 < vectorised.mean() < 1, "the sample should contain both costly and free states"


def test_import_and_make_print_no_unrelated_notices(tmp_path):
    """gymnasium-robotics' Adroit notice and MuJoCo's settotalmass deprecation are dropped;
    nothing else is printed and no MUJOCO_LOG.TXT lands in the working directory."""
    import subprocess
    import sys

    code = (
        "import warnings; warnings.simplefilter('error')\n"
        "import exicl_envs, gymnasium\n"
        "env = gymnasium.make('ExICL/HalfCheetah-Obstacle-v0'); env.reset(seed=0); env.close()\n"
        "print('made')"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "made\n" and done.stderr == ""
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
