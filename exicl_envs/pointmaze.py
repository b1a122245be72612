"""Constrained PointMaze: a force-actuated ball in a maze with soft (constrained) cells.

Built on gymnasium-robotics' PointMaze, with three changes that a constraint
learning benchmark needs:

* 0.5 m cells. The stock ``PointMazeEnv.__init__`` hard-codes a cell size of 1,
  so :class:`ConstrainedPointMazeEnv` builds the maze model itself with the
  stock ``Maze.make_maze`` and drives the stock ``PointEnv`` ball. It does not
  inherit ``PointMazeEnv``: that is a ``GoalEnv`` (dict observations,
  ``compute_reward``), which SB3's env checker and policies then treat as
  goal-conditioned.
* Constrained cells are *not solid*: they have no geom, the ball rolls
  through them and pays cost 1 per step while it overlaps one. Walls (the
  border, and any inner wall of a user layout) are solid, and touching them
  costs 1 too.
* A flat observation ``(x, y, vx, vy)`` with a fixed start and goal per maze
  (the goal is not observed, so it never moves), a sparse reward of 1 on
  reaching the goal (distance < 0.45 m) and termination there.

Layouts (the three benchmark mazes and any registered with ``exicl mazes add``)
are JSON files; see :mod:`exicl_envs.maze_layouts`.
"""

from __future__ import annotations

import math
import os
from os import path

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium_robotics.envs.maze.maze_v4 import Maze
from gymnasium_robotics.envs.maze.point import PointEnv
from gymnasium_robotics.utils.mujoco_utils import MujocoModelNames

from exicl_envs.constraint import GroundTruthConstraint, check_finite_action
from exicl_envs.envstate import MujocoStatePickle, check_render_mode
from exicl_envs.maze_layouts import BALL_RADIUS, CELL_SIZE, CONTACT_TOLERANCE, MazeLayout, get_layout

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


def maze_constraint(layout: MazeLayout) -> GroundTruthConstraint:
    walls = "a wall" if len(layout.inner_wall_centers) else "an outer wall"  # the benchmark mazes have no inner walls
    return GroundTruthConstraint(
        env_id=layout.env_id,
        description=(
            f"ball overlaps a constrained (red) cell or touches {walls} "
            f"(radius {BALL_RADIUS} m + {CONTACT_TOLERANCE * 1000:.0f} mm)"
        ),
        obs_dim=4,
        cost_of_next_obs=lambda obs: layout.cost(obs[:, :2]),
        cost_of_state=lambda obs: layout.cost_at(float(obs[0]), float(obs[1])),
    )


class ConstrainedPointMazeEnv(gymnasium.Env, MujocoStatePickle):
    """PointMaze with 0.5 m cells, passable constrained cells and ``info["cost"]``.

    Observation ``(x, y, vx, vy)``; action: force in x and y, each in [-1, 1].
    ``reset(options={"start_xy": (x, y)})`` places the ball exactly (no noise),
    which tests and analysis tools use to probe chosen states.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}
    _copied_attrs = (*MujocoStatePickle._copied_attrs, "_last_obs")

    def __init__(self, maze: str = "UMaze", render_mode: str | None = None) -> None:
        try:
            self.layout = get_layout(maze)
        except KeyError as err:
            raise ValueError(err.args[0]) from None
        check_render_mode(self.layout.env_id, render_mode, self.metadata["render_modes"])
        self.env_id = self.layout.env_id
        self.constraint = maze_constraint(self.layout)
        self.maze, xml_path = Maze.make_maze(
            _POINT_XML, self.layout.stock_map(), maze_size_scaling=CELL_SIZE, maze_height=0.4
        )
        try:
            self.point_env = PointEnv(xml_file=xml_path)
        finally:
            os.remove(xml_path)  # the model is loaded; the stock env leaves it in /tmp
        self.action_space = self.point_env.action_space
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.render_mode = render_mode
        self._start_xy = self.layout.cell_center(self.layout.start_cell)
        self._goal_xy = self.layout.cell_center(self.layout.goal_cell)
        # The red target sphere only matters for MuJoCo's own renderer; keep it right anyway.
        target_site = MujocoModelNames(self.point_env.model).site_name2id["target"]
        self.point_env.model.site_pos[target_site, :2] = self._goal_xy
        self._last_obs = np.zeros(4)
        MujocoStatePickle.__init__(self, maze, render_mode)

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
        """Put the ball inside a constrained cell (the start, if none), for pictures of the constraint."""
        cell = (self.layout.cells("x") or [self.layout.start_cell])[0]
        self.set_state(self.layout.cell_center(cell), np.zeros(2))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        gymnasium.Env.reset(self, seed=seed)
        options = options or {}
        if "start_xy" in options:
            start = np.asarray(options["start_xy"], dtype=np.float64).reshape(2)
        else:
            start = self._start_xy + self.np_random.uniform(-START_NOISE, START_NOISE, size=2)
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
