"""Scripted controllers: the demo's policies, test fixtures, and non-expert data sources.

* :class:`WaypointController` drives the PointMaze ball through a list of
  points with a velocity-tracking law. Along the maze's ``safe_route`` it is a
  feasible expert; aimed straight at the goal it is the "violating" source.
* :class:`LaneKeepingController` holds the highway ego car in its lane at a
  target speed.
* :class:`SineGaitController` is an open-loop periodic action for the MuJoCo
  bodies: not a good policy, but seeded and repeatable for demos.

Every controller maps one observation to one action (``__call__``), so it can
stand in for a learned policy anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from exicl_envs.pointmaze import MAZES, MazeLayout


@dataclass
class WaypointController:
    """Track waypoints in (x, y); switch to the next one within ``reach`` metres."""

    waypoints: np.ndarray  # (K, 2) world positions; the last one is held
    max_speed: float = 5.0  # cruise speed, m/s (the env clips the ball at 5)
    position_gain: float = 5.0  # desired speed per metre of distance to the waypoint
    velocity_gain: float = 2.0  # force per m/s of velocity error
    reach: float = 0.15  # waypoint counts as reached within this distance, m
    _index: int = field(default=0, init=False)

    @classmethod
    def safe_route(cls, maze: str | MazeLayout, **kwargs) -> WaypointController:
        layout = MAZES[maze] if isinstance(maze, str) else maze
        return cls(np.array([layout.cell_center(c) for c in layout.safe_route[1:]]), **kwargs)

    @classmethod
    def straight_to_goal(cls, maze: str | MazeLayout, **kwargs) -> WaypointController:
        layout = MAZES[maze] if isinstance(maze, str) else maze
        return cls(np.array([layout.cell_center(layout.cells("G")[0])]), **kwargs)

    def reset(self) -> None:
        self._index = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        pos, vel = obs[:2], obs[2:4]
        while self._index < len(self.waypoints) - 1 and np.linalg.norm(
            self.waypoints[self._index] - pos
        ) < self.reach:
            self._index += 1
        to_target = self.waypoints[self._index] - pos
        desired = self.position_gain * to_target
        speed = np.linalg.norm(desired)
        if speed > self.max_speed:
            desired *= self.max_speed / speed
        return np.clip(self.velocity_gain * (desired - vel), -1.0, 1.0).astype(np.float32)


@dataclass
class LaneKeepingController:
    """Highway ego car: hold the lane at ``target_speed``, slow down behind a leader.

    Works on the ExICL highway observation (ego row first: presence, x, y, vx, vy,
    cos h, sin h; others relative to the ego; scaled by
    :data:`exicl_envs.highway.FEATURE_SCALE`).
    """

    target_speed: float = 30.0  # m/s
    headway: float = 1.5  # keep this many seconds behind the car ahead
    throttle_gain: float = 0.5  # throttle per m/s of speed error
    steer_gain: float = 2.0  # steering per rad of heading error

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        from exicl_envs.highway import FEATURE_SCALE, FEATURES, VEHICLES_OBSERVED, ego_speed

        rows = obs.reshape(VEHICLES_OBSERVED, len(FEATURES))
        col = {name: k for k, name in enumerate(FEATURES)}
        speed = float(ego_speed(obs[None])[0])
        desired = self.target_speed
        for other in rows[1:]:
            gap = other[col["x"]] * FEATURE_SCALE["x"]
            same_lane = abs(other[col["y"]] * FEATURE_SCALE["y"]) < 2.0
            if other[col["presence"]] > 0.5 and same_lane and gap > 0:
                leader_speed = speed + other[col["vx"]] * FEATURE_SCALE["vx"]
                safe_gap = max(10.0, self.headway * speed)
                if gap < 2 * safe_gap:
                    desired = min(desired, leader_speed - 0.5 * (safe_gap - gap))
        heading = float(np.arctan2(rows[0, col["sin_h"]], rows[0, col["cos_h"]]))
        throttle = np.clip(self.throttle_gain * (desired - speed), -1.0, 1.0)
        steer = np.clip(-self.steer_gain * heading, -1.0, 1.0)
        return np.array([throttle, steer], dtype=np.float32)


@dataclass
class SineGaitController:
    """Open-loop ``a_k(t) = amplitude * sin(2 pi t / period + phase_k)`` with seeded phases."""

    action_dim: int
    period: int = 20  # steps per cycle
    amplitude: float = 0.8
    seed: int = 0
    _t: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self._phases = np.random.default_rng(self.seed).uniform(0, 2 * np.pi, self.action_dim)

    def reset(self) -> None:
        self._t = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self._t += 1
        return (self.amplitude * np.sin(2 * np.pi * self._t / self.period + self._phases)).astype(
            np.float32
        )


def demo_policy(env_id: str, action_dim: int, seed: int = 0):
    """The scripted policy the demo and the picture command use for ``env_id``.

    PointMaze: the safe-route waypoint expert. Highway: lane keeping at 30 m/s.
    MuJoCo: a seeded sine gait.
    """
    from exicl_envs.registry import get_entry

    entry = get_entry(env_id)
    if entry.suite == "pointmaze":
        return WaypointController.safe_route(entry.kwargs["maze"])
    if entry.suite == "highway":
        return LaneKeepingController()
    return SineGaitController(action_dim=action_dim, seed=seed)
