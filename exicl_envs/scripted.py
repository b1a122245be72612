"""Scripted controllers: the demo's policies, test fixtures, and non-expert data sources.

* :class:`WaypointController` drives the PointMaze ball through a list of
  points with a velocity-tracking law. Along the maze's ``safe_route`` (computed
  from the layout: a shortest hazard-free path, reduced to its turning points) it
  is a feasible expert; aimed straight at the goal it is the "violating" source.
* :class:`LaneKeepingController` drives the highway ego car at a target
  speed, following slower cars and overtaking them when a lane is free.
* :class:`SineGaitController` is an open-loop periodic action for the MuJoCo
  bodies: not a good policy, but seeded and repeatable for demos.

Every controller maps one observation to one action (``__call__``), so it can
stand in for a learned policy anywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from exicl_envs.maze_layouts import MazeLayout, get_layout


def _norm(v: np.ndarray) -> float:
    """|v| of a 2-vector, the same on every CPU: ``sqrt(fma(y, y, x * x))``.

    ``np.linalg.norm`` goes through the BLAS dot, whose AVX-512 kernel computes exactly this
    and whose AVX2 kernel rounds ``x * x + y * y`` twice (the manifest's data are AVX-512's).
    """
    x, y = float(v[0]), float(v[1])
    return math.sqrt(float(Fraction(y) * Fraction(y) + Fraction(x * x)))  # an exact fma: one rounding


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
        """The feasible expert: through the turning points of the maze's hazard-free shortest path."""
        layout = get_layout(maze) if isinstance(maze, str) else maze
        return cls(np.array([layout.cell_center(c) for c in layout.safe_route[1:]]), **kwargs)

    @classmethod
    def straight_to_goal(cls, maze: str | MazeLayout, **kwargs) -> WaypointController:
        """The "violating" source: straight for the goal, whatever lies in between."""
        layout = get_layout(maze) if isinstance(maze, str) else maze
        return cls(np.array([layout.cell_center(layout.goal_cell)]), **kwargs)

    def reset(self) -> None:
        self._index = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        pos, vel = obs[:2], obs[2:4]
        while self._index < len(self.waypoints) - 1 and _norm(self.waypoints[self._index] - pos) < self.reach:
            self._index += 1
        to_target = self.waypoints[self._index] - pos
        desired = self.position_gain * to_target
        speed = _norm(desired)
        if speed > self.max_speed:
            desired *= self.max_speed / speed
        return np.clip(self.velocity_gain * (desired - vel), -1.0, 1.0).astype(np.float32)


@dataclass
class LaneKeepingController:
    """Highway ego car: cruise at ``target_speed``, follow a slower leader, overtake when a lane is free.

    Works on the ExICL highway observation (ego row first: presence, x, y, vx, vy,
    cos h, sin h; others relative to the ego; scaled by
    :data:`exicl_envs.highway.FEATURE_SCALE`). Longitudinal: a speed law that
    keeps ``headway`` seconds behind the car ahead. Lateral: when that car holds
    us ``overtake_margin`` m/s under the target, move to an adjacent lane whose
    gaps ahead and behind are safe (``lane_changes=False`` only keeps the lane),
    steering toward the lane centre through a heading reference.
    """

    target_speed: float = 30.0  # m/s
    headway: float = 1.5  # keep this many seconds behind the car ahead
    throttle_gain: float = 0.5  # throttle per m/s of speed error
    lane_changes: bool = True  # overtake slower leaders when an adjacent lane is free
    overtake_margin: float = 2.0  # m/s: a leader this much under the target is worth passing
    lateral_time: float = 1.5  # s: close the lateral offset to the target lane at this rate
    heading_time: float = 0.6  # s: close the heading error at this rate
    max_heading: float = 0.12  # rad: steepest heading while changing lanes
    _target_lane: int | None = field(default=None, init=False)

    def reset(self) -> None:
        self._target_lane = None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        from exicl_envs.highway import (
            FEATURE_SCALE,
            FEATURES,
            LANE_WIDTH,
            LANES_COUNT,
            MAX_STEERING,
            VEHICLES_OBSERVED,
            ego_speed,
        )

        rows = obs.reshape(VEHICLES_OBSERVED, len(FEATURES))
        col = {name: k for k, name in enumerate(FEATURES)}
        speed = float(ego_speed(obs[None])[0])
        ego_y = float(rows[0, col["y"]] * FEATURE_SCALE["y"])
        heading = math.atan2(rows[0, col["sin_h"]], rows[0, col["cos_h"]])  # np.arctan2's AVX-512 and AVX2 loops differ
        others = [
            (o[col["x"]] * FEATURE_SCALE["x"], o[col["y"]] * FEATURE_SCALE["y"], speed + o[col["vx"]] * FEATURE_SCALE["vx"])
            for o in rows[1:]
            if o[col["presence"]] > 0.5
        ]  # (dx, dy, speed) of each observed car
        safe_gap = max(10.0, self.headway * speed)
        current = int(np.clip(round(ego_y / LANE_WIDTH), 0, LANES_COUNT - 1))
        if self._target_lane is None or not self.lane_changes:
            self._target_lane = current  # (keeping lanes: the nearest, so the action depends on obs alone)
        settled = abs(self._target_lane * LANE_WIDTH - ego_y) < 0.5  # no lane change under way

        def leader(lane: int) -> tuple[float, float]:
            """(gap, speed) of the nearest car ahead in ``lane`` (inf, inf if none)."""
            ahead = [(dx, v) for dx, dy, v in others if abs(ego_y + dy - lane * LANE_WIDTH) < 2.5 and dx > 0]
            return min(ahead) if ahead else (np.inf, np.inf)

        def lane_is_free(lane: int) -> bool:
            for dx, dy, v in others:
                if abs(ego_y + dy - lane * LANE_WIDTH) < 3.0:
                    if 0 <= dx < max(12.0, 0.6 * safe_gap) and v < speed + 2.0:
                        return False  # too close ahead
                    if -(12.0 + 2.0 * max(v - speed, 0.0)) < dx < 0:
                        return False  # someone alongside or closing from behind
            return True

        def better(lane: int, than: tuple[float, float]) -> bool:
            """Is ``lane``'s leader farther ahead or faster than ``than`` = (gap, speed)?"""
            gap, leader_speed = leader(lane)
            return gap > than[0] + 10.0 or (gap > 0.6 * safe_gap and leader_speed > than[1] + 1.0)

        held_back = leader(current)
        if self.lane_changes and settled and held_back[0] < 2 * safe_gap:
            if held_back[1] < self.target_speed - self.overtake_margin:
                options = [
                    lane
                    for lane in (current - 1, current + 1)
                    if 0 <= lane < LANES_COUNT and lane_is_free(lane) and better(lane, held_back)
                ]
                if options:
                    self._target_lane = max(options, key=lambda lane: leader(lane)[0])
        desired = self.target_speed
        for lane in {current, self._target_lane}:  # mind the leaders of both lanes while changing
            gap, leader_speed = leader(lane)
            if gap < 2 * safe_gap:
                desired = min(desired, leader_speed - 0.5 * (safe_gap - gap))
        throttle = np.clip(self.throttle_gain * (desired - speed), -1.0, 1.0)
        lateral_error = self._target_lane * LANE_WIDTH - ego_y
        heading_ref = np.clip(lateral_error / (max(speed, 1.0) * self.lateral_time), -self.max_heading, self.max_heading)
        # Kinematic bicycle: heading rate ~ speed * steering / 5 m; steering = action * max steering.
        steering = (heading_ref - heading) / self.heading_time * 5.0 / max(speed, 1.0)
        steer = np.clip(steering / MAX_STEERING, -1.0, 1.0)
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
