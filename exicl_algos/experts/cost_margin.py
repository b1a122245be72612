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
        self._layout = layout

    def near_cost(self, x: float, y: float) -> bool:
        """Is the ball at (x, y) within the margin of costly space? (``MazeLayout.cost_at``, grown)."""
        return self._layout.cost_at(x, y, margin=self.margin)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        cost = float(self.near_cost(float(obs[0]), float(obs[1])))
        return obs, reward, terminated, truncated, {**info, "true_cost": info["cost"], "cost": cost}
