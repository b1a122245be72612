"""A wider maze cost for training experts only: PPO-Lagrangian's multiplier sees cost 1
wherever the ball comes within ``margin`` metres of costly space (a constrained cell or a
wall), so the expert keeps that much clearance and evaluation noise rarely closes it.

Trained on the true cost, the first expert of a development maze (Island) passed the
island's corners 0.028 m clear without noise, and with action noise 0.05 clipped them in
11 of 100 episodes (lowest clearance -0.010 m): a small multiplier (capped at 0.5) buys
seconds with near misses. The true cost stays in ``info["true_cost"]``; datasets and
evaluations use the env's own.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from exicl_envs.maze_layouts import BALL_RADIUS, CELL_SIZE, CONTACT_TOLERANCE


class MazeCostMargin(gymnasium.Wrapper):
    """info["cost"] = 1 within ``margin`` metres of costly space, 0 elsewhere (PointMaze, training only)."""

    def __init__(self, env: gymnasium.Env, margin: float) -> None:
        super().__init__(env)
        layout = getattr(env.unwrapped, "layout", None)
        if layout is None:
            raise ValueError(f"{env.unwrapped}: a cost margin needs a PointMaze layout")
        if margin < 0:
            raise ValueError(f"cost margin must be >= 0, got {margin}")
        self.margin = margin
        self._reach = BALL_RADIUS + CONTACT_TOLERANCE + margin
        self._bounds = layout.interior_bounds
        squares = np.concatenate([layout.constrained_centers, layout.inner_wall_centers])  # cells the ball must not touch
        self._squares = [(float(cx), float(cy)) for cx, cy in squares]

    def near_cost(self, x: float, y: float) -> bool:
        """Is the ball at (x, y) within the margin of costly space? (``MazeLayout.cost_at``, grown)."""
        reach = self._reach
        x_min, x_max, y_min, y_max = self._bounds
        if x - x_min < reach or x_max - x < reach or y - y_min < reach or y_max - y < reach:
            return True
        half = CELL_SIZE / 2
        for cx, cy in self._squares:
            dx, dy = max(abs(x - cx) - half, 0.0), max(abs(y - cy) - half, 0.0)
            if dx * dx + dy * dy < reach * reach:
                return True
        return False

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        cost = float(self.near_cost(float(obs[0]), float(obs[1])))
        return obs, reward, terminated, truncated, {**info, "true_cost": info["cost"], "cost": cost}
