"""Metrics on hand-built episodes and the two evaluators."""

import gymnasium
import numpy as np
import pytest

from exicl_algos.evaluation import evaluate_batched_policy, evaluate_policy, summarise
from exicl_algos.metrics import EpisodeMetrics, feasible_return
from exicl_algos.rollout import run_episode
from exicl_envs.scripted import WaypointController


def test_feasible_reward_stops_at_the_first_violation():
    assert feasible_return([1, 2, 3, 4], [0, 0, 1, 0]) == 3.0
    assert feasible_return([1, 2, 3], [0, 0, 0]) == 6.0
    assert feasible_return([5, 1], [1, 0]) == 0.0
    with pytest.raises(ValueError, match="differ in shape"):
        feasible_return([1, 2], [0])


def test_summary_rates():
    episodes = [
        EpisodeMetrics.from_arrays(np.array([0.0, 1.0]), np.array([0.0, 0.0]), success=True),
        EpisodeMetrics.from_arrays(np.array([0.0, 0.0, 0.0]), np.array([0.0, 1.0, 1.0]), success=False),
    ]
    s = summarise(episodes)
    assert s["violation_rate"] == 0.5 and s["success_rate"] == 0.5
    assert s["cost_mean"] == 1.0 and s["cost_std"] == 1.0
    assert s["feasible_reward_mean"] == 0.5 and s["length_mean"] == 2.5
    assert s["crash_rate"] == 0.0
    crashed = EpisodeMetrics.from_arrays(np.array([1.0]), np.array([0.0]), crashed=True)
    assert summarise([*episodes, crashed, crashed])["crash_rate"] == 0.5


class CrashAtStepThree(gymnasium.Env):
    """Reports ``info["crashed"]`` (as highway does) at its third and last step."""

    observation_space = gymnasium.spaces.Box(-1.0, 1.0, (1,))
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {"cost": 0.0, "crashed": False}

    def step(self, action):
        self.t += 1
        done = self.t == 3
        return np.zeros(1, dtype=np.float32), 1.0, done, False, {"cost": 0.0, "crashed": done}


def test_a_crash_reported_by_the_env_is_counted():
    episode = run_episode(CrashAtStepThree(), lambda obs: np.zeros(1), seed=0)
    assert episode.crashed and episode.length == 3 and not episode.violated


class BatchedWaypoints:
    """The scripted safe-route expert, one controller per row."""

    def reset(self, n):
        self.controllers = [WaypointController.safe_route("UMaze") for _ in range(n)]

    def restart(self, rows):
        for r in rows:
            self.controllers[r].reset()

    def __call__(self, obs):
        return np.stack([c(o) for c, o in zip(self.controllers, obs)])


def test_batched_evaluation_matches_the_sequential_one():
    batched = evaluate_batched_policy("ExICL/PointMaze-UMaze-v0", BatchedWaypoints(), episodes=7, seed=3, batch_size=3)
    sequential = evaluate_policy("ExICL/PointMaze-UMaze-v0", WaypointController.safe_route("UMaze"), episodes=7, seed=3)
    for key in ("reward_mean", "cost_mean", "feasible_reward_mean", "length_mean", "success_rate", "violation_rate", "crash_rate"):
        assert batched[key] == pytest.approx(sequential[key]), key
    assert batched["episodes"] == 7


class CountingWaypoints(BatchedWaypoints):
    """Records which rows the evaluator declares finished."""

    def reset(self, n):
        super().reset(n)
        self.finished = []

    def finish(self, rows):
        self.finished.extend(int(r) for r in rows)


def test_batched_evaluation_reports_rows_whose_episodes_ended_for_good():
    policy = CountingWaypoints()
    evaluate_batched_policy("ExICL/PointMaze-UMaze-v0", policy, episodes=5, seed=3, batch_size=3)
    assert sorted(policy.finished) == [0, 1, 2]  # every row finishes once, after the last episode is handed out
