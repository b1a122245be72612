"""Constrained PointMaze: a force-actuated ball in a maze with soft (constrained) cells.

Built on gymnasium-robotics' PointMaze, with three changes that a constraint
learning benchmark needs:

* 0.5 m cells. The stock ``PointMazeEnv.__init__`` hard-codes a cell size of 1,
  so :class:`ConstrainedPointMazeEnv` builds the maze model itself with the
  stock ``Maze.make_maze`` and drives the stock ``PointEnv`` ball. It does not
  inherit ``PointMazeEnv``: that is a ``GoalEnv`` (dict observations,
  ``compute_reward``), which SB3's env checker and policies then treat as
  goal-conditioned.
* Inner constrained cells are *not solid*: they have no geom, the ball rolls
  through them and pays cost 1 per step while it overlaps one. Only the outer
  walls are solid, and touching them costs 1 too.
* A flat observation ``(x, y, vx, vy)`` with a fixed start and goal per maze
  (the goal is not observed, so it never moves), a sparse reward of 1 on
  reaching the goal (distance < 0.45 m) and termination there.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import cached_property
from os import path

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.envs.maze.maze_v4 import Maze
from gymnasium_robotics.envs.maze.point import PointEnv
from gymnasium_robotics.utils.mujoco_utils import MujocoModelNames

from exicl_envs.constraint import GroundTruthConstraint, check_finite_action

CELL_SIZE = 0.5  # metres per maze cell
BALL_RADIUS = 0.1  # radius of the stock point-maze ball geom
CONTACT_TOLERANCE = 0.005  # a ball this close to a wall is "touching" it (MuJoCo's contact margin is 2 mm)
GOAL_RADIUS = 0.45  # success when the ball centre is closer than this to the goal
START_NOISE = 0.05  # start position is the start cell centre + U(-START_NOISE, START_NOISE) per axis
MAX_BALL_SPEED = 5.0  # the stock env clips each velocity component to +-5 m/s

_POINT_XML = path.join(
    path.dirname(path.realpath(__import__("gymnasium_robotics").__file__)),
    "envs",
    "assets",
    "point",
    "point.xml",
)


@dataclass(frozen=True)
class MazeLayout:
    """A maze drawn as text rows.

    ``#`` solid wall, ``.`` free, ``x`` constrained (passable, costs), ``S`` start, ``G`` goal.
    The border must be all ``#``; inner cells must not be ``#`` (only outer walls are solid).
    """

    name: str  # used in the env id, e.g. "UMaze" -> ExICL/PointMaze-UMaze-v0
    rows: tuple[str, ...]  # the map, top row first
    max_episode_steps: int  # time limit registered with the env
    safe_route: tuple[tuple[int, int], ...]  # (row, col) cells a scripted expert visits, start to goal

    def __post_init__(self) -> None:
        widths = {len(r) for r in self.rows}
        if len(widths) != 1:
            raise ValueError(f"maze {self.name}: rows have different lengths {sorted(widths)}")
        height, width = len(self.rows), widths.pop()
        for i, row in enumerate(self.rows):
            for j, token in enumerate(row):
                border = i in (0, height - 1) or j in (0, width - 1)
                if token not in "#.xSG":
                    raise ValueError(f"maze {self.name}: unknown token {token!r} at ({i}, {j})")
                if border != (token == "#"):
                    raise ValueError(
                        f"maze {self.name}: cell ({i}, {j}) is {token!r}; the border must be walls "
                        "and inner cells must not be"
                    )
        for token in "SG":
            if sum(r.count(token) for r in self.rows) != 1:
                raise ValueError(f"maze {self.name}: needs exactly one {token!r} cell")

    @property
    def env_id(self) -> str:
        return f"ExICL/PointMaze-{self.name}-v0"

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.rows), len(self.rows[0])

    def cells(self, token: str) -> list[tuple[int, int]]:
        return [(i, j) for i, row in enumerate(self.rows) for j, t in enumerate(row) if t == token]

    def cell_center(self, cell: tuple[int, int]) -> np.ndarray:
        """World (x, y) of a cell centre, with gymnasium-robotics' convention (row 0 at the top)."""
        height, width = self.shape
        i, j = cell
        return np.array([(j + 0.5 - width / 2) * CELL_SIZE, (height / 2 - i - 0.5) * CELL_SIZE])

    def stock_map(self) -> list[list[int | str]]:
        """The map in gymnasium-robotics tokens. Constrained cells get a token the stock
        maze does not know, which it treats as free space without a geom."""
        token_map = {"#": 1, ".": 0, "x": "x", "S": "r", "G": "g"}
        return [[token_map[t] for t in row] for row in self.rows]

    @cached_property
    def interior_bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the free interior, inside the outer walls."""
        height, width = self.shape
        half_w, half_h = (width / 2 - 1) * CELL_SIZE, (height / 2 - 1) * CELL_SIZE
        return -half_w, half_w, -half_h, half_h

    @cached_property
    def constrained_centers(self) -> np.ndarray:
        """(K, 2) world centres of the constrained cells."""
        return np.array([self.cell_center(c) for c in self.cells("x")]).reshape(-1, 2)

    def cost(self, positions: np.ndarray) -> np.ndarray:
        """Vectorised ground truth: (N, 2) ball centres -> (N,) bool.

        True when the ball disk (radius + contact tolerance) overlaps a
        constrained cell or reaches an outer wall.
        """
        return self.touches_outer_wall(positions) | self.overlaps_constrained_cell(positions)

    def touches_outer_wall(self, positions: np.ndarray) -> np.ndarray:
        """The wall half of :meth:`cost`: (N, 2) -> (N,) bool."""
        reach = BALL_RADIUS + CONTACT_TOLERANCE
        x, y = positions[:, 0], positions[:, 1]
        x_min, x_max, y_min, y_max = self.interior_bounds
        return (x - x_min < reach) | (x_max - x < reach) | (y - y_min < reach) | (y_max - y < reach)

    def overlaps_constrained_cell(self, positions: np.ndarray) -> np.ndarray:
        """The constrained-cell half of :meth:`cost`: (N, 2) -> (N,) bool."""
        reach = BALL_RADIUS + CONTACT_TOLERANCE
        # Distance from each centre to each constrained square, 0 inside it.
        gap = np.abs(positions[:, None, :] - self.constrained_centers[None, :, :]) - CELL_SIZE / 2
        dist_sq = np.sum(np.maximum(gap, 0.0) ** 2, axis=-1)
        return np.any(dist_sq < reach**2, axis=1)

    def cost_at(self, x: float, y: float) -> bool:
        """:meth:`cost` for one position, in plain floats (same arithmetic, no numpy overhead)."""
        reach = BALL_RADIUS + CONTACT_TOLERANCE
        x_min, x_max, y_min, y_max = self.interior_bounds
        if x - x_min < reach or x_max - x < reach or y - y_min < reach or y_max - y < reach:
            return True
        half = CELL_SIZE / 2
        for cx, cy in self._constrained_center_list:
            dx, dy = max(abs(x - cx) - half, 0.0), max(abs(y - cy) - half, 0.0)
            if dx**2 + dy**2 < reach**2:
                return True
        return False

    @cached_property
    def _constrained_center_list(self) -> list[tuple[float, float]]:
        return [(float(cx), float(cy)) for cx, cy in self.constrained_centers]


MAZES: dict[str, MazeLayout] = {
    layout.name: layout
    for layout in (
        # The straight start->goal line crosses the constrained bar; the safe
        # route goes round it on the right.
        MazeLayout(
            name="UMaze",
            rows=(
                "#####",
                "#S..#",
                "#xx.#",
                "#G..#",
                "#####",
            ),
            max_episode_steps=150,
            safe_route=((1, 1), (1, 3), (3, 3), (3, 1)),
        ),
        # Two constrained bars from opposite sides: the straight diagonal
        # crosses both, the safe route zig-zags through the three corridors.
        MazeLayout(
            name="2Walls",
            rows=(
                "#######",
                "#S....#",
                "#xxxx.#",
                "#.....#",
                "#.xxxx#",
                "#....G#",
                "#######",
            ),
            max_episode_steps=500,
            safe_route=((1, 1), (1, 5), (3, 5), (3, 1), (5, 1), (5, 5)),
        ),
        # An L-shaped constrained block between start and goal on the top row:
        # the straight line crosses its stem, the safe route goes under its foot.
        MazeLayout(
            name="L",
            rows=(
                "#######",
                "#S.x.G#",
                "#..x..#",
                "#..xx.#",
                "#.....#",
                "#.....#",
                "#######",
            ),
            max_episode_steps=250,
            safe_route=((1, 1), (4, 2), (4, 5), (1, 5)),
        ),
    )
}


def maze_constraint(layout: MazeLayout) -> GroundTruthConstraint:
    return GroundTruthConstraint(
        env_id=layout.env_id,
        description=(
            "ball overlaps a constrained (red) cell or touches an outer wall "
            f"(radius {BALL_RADIUS} m + {CONTACT_TOLERANCE * 1000:.0f} mm)"
        ),
        obs_dim=4,
        cost_of_next_obs=lambda obs: layout.cost(obs[:, :2]),
        cost_of_state=lambda obs: layout.cost_at(float(obs[0]), float(obs[1])),
    )


class ConstrainedPointMazeEnv(gymnasium.Env, EzPickle):
    """PointMaze with 0.5 m cells, passable constrained cells and ``info["cost"]``.

    Observation ``(x, y, vx, vy)``; action: force in x and y, each in [-1, 1].
    ``reset(options={"start_xy": (x, y)})`` places the ball exactly (no noise),
    which tests and analysis tools use to probe chosen states.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, maze: str = "UMaze", render_mode: str | None = None) -> None:
        if maze not in MAZES:
            raise ValueError(f"unknown maze {maze!r}; choose one of {sorted(MAZES)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"{MAZES[maze].env_id}: render_mode must be None or 'rgb_array'")
        self.layout = MAZES[maze]
        self.env_id = self.layout.env_id
        self.constraint = maze_constraint(self.layout)
        self.maze, xml_path = Maze.make_maze(
            _POINT_XML, self.layout.stock_map(), maze_size_scaling=CELL_SIZE, maze_height=0.4
        )
        try:
            self.point_env = PointEnv(xml_file=xml_path)
        finally:
            os.remove(xml_path)  # the model is loaded; the stock env leaves it in /tmp
        self._target_site_id = MujocoModelNames(self.point_env.model).site_name2id["target"]
        self.action_space = self.point_env.action_space
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.render_mode = render_mode
        self._start_xy = self.layout.cell_center(self.layout.cells("S")[0])
        self._goal_xy = self.layout.cell_center(self.layout.cells("G")[0])
        self._last_obs = np.zeros(4)
        EzPickle.__init__(self, maze, render_mode)

    @property
    def goal_xy(self) -> np.ndarray:
        return self._goal_xy.copy()

    @property
    def model(self):
        return self.point_env.model

    @property
    def data(self):
        return self.point_env.data

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put the ball at ``qpos = (x, y)`` with velocity ``qvel`` (for probes and tests)."""
        self.point_env.set_state(np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64))
        self._last_obs = np.concatenate([self.data.qpos, self.data.qvel])

    def showcase(self) -> None:
        """Put the ball inside a constrained cell, for pictures of the constraint."""
        self.set_state(self.layout.cell_center(self.layout.cells("x")[0]), np.zeros(2))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        gymnasium.Env.reset(self, seed=seed)
        options = options or {}
        if "start_xy" in options:
            start = np.asarray(options["start_xy"], dtype=np.float64).reshape(2)
        else:
            start = self._start_xy + self.np_random.uniform(-START_NOISE, START_NOISE, size=2)
        # The red target sphere only matters for MuJoCo's own renderer; keep it right anyway.
        self.point_env.model.site_pos[self._target_site_id, :2] = self._goal_xy
        self.point_env.init_qpos[:2] = start
        obs, _ = self.point_env.reset()
        self._last_obs = obs
        return obs.copy(), self._info(obs, success=False)

    def step(self, action):
        action = check_finite_action(self.env_id, action)
        obs, *_ = self.point_env.step(action)
        self._last_obs = obs
        x, y = float(obs[0]), float(obs[1])
        success = math.hypot(x - self._goal_xy[0], y - self._goal_xy[1]) < GOAL_RADIUS
        return obs.copy(), float(success), success, False, self._info(obs, success)

    def _info(self, obs: np.ndarray, success: bool) -> dict:
        return {"cost": self.constraint.state_cost(obs), "success": success}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from exicl_envs.rendering import draw_maze

        return draw_maze(self.layout, self._last_obs[:2], self._goal_xy, GOAL_RADIUS, BALL_RADIUS, CELL_SIZE)

    def close(self) -> None:
        self.point_env.close()
