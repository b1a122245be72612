"""Every ExICL id: bad render modes fail at make; copies and pickles continue the same episode."""

import copy
import pickle

import gymnasium
import numpy as np
import pytest

import exicl_envs

ALL_IDS = list(exicl_envs.ENV_IDS)
COPIERS = {"deepcopy": copy.deepcopy, "pickle": lambda env: pickle.loads(pickle.dumps(env))}


@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes")  # gymnasium.make only warns
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_unknown_render_mode_is_refused_at_make(env_id):
    with pytest.raises(ValueError, match=rf"{env_id}: unknown render_mode 'garbage'; use None or one of .*'rgb_array'"):
        gymnasium.make(env_id, render_mode="garbage")


@pytest.mark.parametrize("how", COPIERS)
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_copy_of_a_reset_env_continues_its_episode(env_id, how):
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (13, *env.action_space.shape))
    for action in actions[:3]:
        env.step(action)
    twin = COPIERS[how](env)
    for action in actions[3:]:
        obs, reward, terminated, truncated, info = env.step(action)
        twin_obs, twin_reward, twin_terminated, twin_truncated, twin_info = twin.step(action)
        np.testing.assert_array_equal(twin_obs, obs)
        assert (twin_reward, twin_terminated, twin_truncated, twin_info) == (reward, terminated, truncated, info)
    # Each has its own random generator in the same state: the next episodes start alike.
    np.testing.assert_array_equal(twin.reset()[0], env.reset()[0])
    assert twin.spec.id == env_id
    env.close()
    twin.close()


@pytest.mark.parametrize("how", COPIERS)
def test_copy_of_an_env_never_reset_still_needs_a_reset(how):
    twin = COPIERS[how](gymnasium.make("ExICL/PointMaze-UMaze-v0"))
    with pytest.raises(gymnasium.error.ResetNeeded):
        twin.step(np.zeros(2))


@pytest.mark.parametrize(
    "env_id", ["ExICL/PointMaze-L-v0", "ExICL/Walker-LimitedSpeed-v0", "ExICL/Highway-SpeedLimit-v0"]
)
def test_env_that_has_rendered_still_pickles(env_id):
    size = {"width": 64, "height": 48} if exicl_envs.get_entry(env_id).suite == "mujoco" else {}
    env = gymnasium.make(env_id, render_mode="rgb_array", **size)
    env.reset(seed=0)
    frame = env.render()  # opens highway-env's pygame viewer, MuJoCo's GL context
    twin = pickle.loads(pickle.dumps(env))
    twin_frame = twin.render()
    assert twin_frame.shape == frame.shape
    if "Walker" not in env_id:  # MuJoCo's frames can also depend on its renderer's history
        np.testing.assert_array_equal(twin_frame, frame)
    env.close()
    twin.close()
