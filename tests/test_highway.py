"""Highway-SpeedLimit: the ego car can exceed 40 m/s, and then pays cost."""

import gymnasium
import numpy as np
import pytest

from exicl_envs.highway import MAX_EGO_SPEED, SPEED_LIMIT, ego_speed

ENV_ID = "ExICL/Highway-SpeedLimit-v0"


def quiet_road(env, seed=0):
    """Reset, then remove the other cars so speed tests are not ended by a crash."""
    env.reset(seed=seed)
    road = env.unwrapped.road
    road.vehicles = [env.unwrapped.vehicle]
    return env.unwrapped.vehicle


@pytest.mark.parametrize("speed, expected", [(45.0, 1.0), (40.01, 1.0), (40.0, 0.0), (39.0, 0.0), (30.0, 0.0)])
def test_cost_follows_the_ego_speed(speed, expected):
    env = gymnasium.make(ENV_ID)
    ego = quiet_road(env)
    ego.speed = speed
    obs, _, _, _, info = env.step(np.array([0.0, 0.0]))  # zero throttle holds the speed
    assert info["speed"] == pytest.approx(speed, abs=0.5)
    assert info["cost"] == expected == float(info["speed"] > SPEED_LIMIT)
    assert ego_speed(obs[None])[0] == pytest.approx(info["speed"], abs=1e-3)


def test_full_throttle_exceeds_the_limit_and_costs():
    env = gymnasium.make(ENV_ID)
    quiet_road(env)
    speeds, costs, rewards = [], [], []
    for _ in range(60):
        obs, reward, terminated, _, info = env.step(np.array([1.0, 0.0]))
        assert not terminated
        speeds.append(info["speed"])
        costs.append(info["cost"])
        rewards.append(reward)
    speeds, costs = np.array(speeds), np.array(costs)
    assert speeds.max() > SPEED_LIMIT + 5 and speeds.max() <= MAX_EGO_SPEED + 1.5  # soft cap, may overshoot by one step
    np.testing.assert_array_equal(costs, (speeds > SPEED_LIMIT).astype(float))
    # The speed reward keeps rising above the limit, so the constraint binds.
    above = speeds > SPEED_LIMIT + 2
    below = (speeds > 30) & (speeds < SPEED_LIMIT - 2)
    assert np.array(rewards)[above].min() > np.array(rewards)[below].max()


def test_collision_ends_the_episode_with_a_penalty():
    env = gymnasium.make(ENV_ID)
    ego = quiet_road(env)
    from highway_env.vehicle.kinematics import Vehicle

    blocker = Vehicle(env.unwrapped.road, ego.position + np.array([8.0, 0.0]), ego.heading, speed=0.0)
    env.unwrapped.road.vehicles.append(blocker)
    for _ in range(20):
        _, reward, terminated, _, info = env.step(np.array([1.0, 0.0]))
        if terminated:
            break
    assert terminated and info["crashed"] and reward < 0


def drive(controller, seed):
    """One episode with ``controller``; returns (reward, cost, crashed, lane changes)."""
    env = gymnasium.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    controller.reset()
    total, cost, lanes = 0.0, 0.0, set()
    while True:
        obs, reward, terminated, truncated, info = env.step(controller(obs))
        total, cost = total + reward, cost + info["cost"]
        lanes.add(env.unwrapped.vehicle.lane_index[2])
        if terminated or truncated:
            return total, cost, info["crashed"], len(lanes)


def test_scripted_driver_stays_safe_and_overtaking_pays():
    from exicl_envs.scripted import LaneKeepingController

    keeper = drive(LaneKeepingController(target_speed=38.0, lane_changes=False), seed=1000)
    overtaker = drive(LaneKeepingController(target_speed=38.0), seed=1000)
    assert keeper[1:] == (0.0, False, 1)  # no cost, no crash, one lane
    assert overtaker[1] == 0.0 and not overtaker[2] and overtaker[3] > 1
    assert overtaker[0] > keeper[0]  # passing the slow car ahead earns more speed reward
