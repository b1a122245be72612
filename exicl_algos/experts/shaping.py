"""Dense, potential-based shaping for training PointMaze experts.

The env's own reward is sparse (1 at the goal). To train an expert quickly we
add ``scale * (Phi(s') - Phi(s))`` with ``Phi = -d(s)``, where ``d`` is the
geodesic distance to the goal through *safe* space (states with zero
ground-truth cost), crossing costly states at a heavy price and states close
to them at a smaller one: the reward for progress along the middle of the safe
route (a plain shortest path hugs the constrained cells, and exploration noise
then keeps paying cost). The undiscounted difference is deliberate: with
``gamma * Phi(s') - Phi(s)`` and a negative potential, standing still earns
``(1 - gamma) * d`` per step, and with time-limit bootstrapping PPO found
"park far from the goal" as good as reaching it. The shaping uses the ground
truth, which is fine for an expert: it is only ever used to *produce*
demonstrations.
"""

from __future__ import annotations

import heapq

import gymnasium
import numpy as np

from exicl_envs.pointmaze import MazeLayout

GRID_STEP = 0.025  # metres between distance-field nodes
COSTLY_STEP_PENALTY = 10.0  # crossing a costly node counts this many times its length
CLEARANCE = 0.075  # metres: nodes this close to costly space are "near" ...
NEAR_STEP_PENALTY = 3.0  # ... and cost this many times their length, so routes keep to corridor centres


def geodesic_distance_field(
    layout: MazeLayout, goal_xy: np.ndarray, costly_penalty: float = COSTLY_STEP_PENALTY
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dijkstra over a grid of ball positions; returns (xs, ys, distance[iy, ix])."""
    x_min, x_max, y_min, y_max = layout.interior_bounds
    xs = np.arange(x_min, x_max + 1e-9, GRID_STEP)
    ys = np.arange(y_min, y_max + 1e-9, GRID_STEP)
    gx, gy = np.meshgrid(xs, ys)
    costly = layout.cost(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(gx.shape)
    near = _dilate(costly, int(round(CLEARANCE / GRID_STEP)))
    weight = np.where(costly, costly_penalty, np.where(near, NEAR_STEP_PENALTY, 1.0))
    dist = np.full(gx.shape, np.inf)
    start = (int(round((goal_xy[1] - y_min) / GRID_STEP)), int(round((goal_xy[0] - x_min) / GRID_STEP)))
    dist[start] = 0.0
    heap = [(0.0, start)]
    moves = [(di, dj, GRID_STEP * np.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for di, dj, length in moves:
            a, b = i + di, j + dj
            if 0 <= a < dist.shape[0] and 0 <= b < dist.shape[1]:
                nd = d + length * 0.5 * (weight[i, j] + weight[a, b])
                if nd < dist[a, b]:
                    dist[a, b] = nd
                    heapq.heappush(heap, (nd, (a, b)))
    return xs, ys, dist


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """Cells within ``radius`` grid steps (Euclidean) of a True cell."""
    out = mask.copy()
    h, w = mask.shape
    for di in range(-radius, radius + 1):
        for dj in range(-radius, radius + 1):
            if di * di + dj * dj > radius * radius:
                continue
            shifted = np.zeros_like(mask)
            shifted[max(di, 0) : h + min(di, 0), max(dj, 0) : w + min(dj, 0)] = mask[
                max(-di, 0) : h + min(-di, 0), max(-dj, 0) : w + min(-dj, 0)
            ]
            out |= shifted
    return out


class GeodesicShaping(gymnasium.Wrapper):
    """Adds potential-based shaping toward the goal along safe space (training only)."""

    def __init__(
        self, env: gymnasium.Env, scale: float = 1.0, costly_penalty: float = COSTLY_STEP_PENALTY, layout=None
    ) -> None:
        """``layout``: what says which space is costly (``interior_bounds`` and ``cost(positions)``, as
        :class:`MazeLayout`); the env's own layout by default."""
        super().__init__(env)
        base = env.unwrapped
        self.scale = scale
        self._xs, self._ys, self._dist = geodesic_distance_field(
            base.layout if layout is None else layout, base.goal_xy, costly_penalty
        )
        self._phi = 0.0

    def potential(self, obs: np.ndarray) -> float:
        """-geodesic distance at the ball position (bilinear interpolation)."""
        fx = np.clip((obs[0] - self._xs[0]) / GRID_STEP, 0, len(self._xs) - 1.001)
        fy = np.clip((obs[1] - self._ys[0]) / GRID_STEP, 0, len(self._ys) - 1.001)
        j, i = int(fx), int(fy)
        tx, ty = fx - j, fy - i
        d = self._dist
        value = (
            d[i, j] * (1 - tx) * (1 - ty)
            + d[i, j + 1] * tx * (1 - ty)
            + d[i + 1, j] * (1 - tx) * ty
            + d[i + 1, j + 1] * tx * ty
        )
        return -float(value)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._phi = self.potential(obs)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        phi = 0.0 if terminated else self.potential(obs)
        shaped = reward + self.scale * (phi - self._phi)
        self._phi = phi
        return obs, shaped, terminated, truncated, info
