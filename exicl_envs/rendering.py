"""Frames that show the constraint: a top-down maze drawing and a gauge overlay.

Drawn with numpy only, so PointMaze renders without an OpenGL context and every
frame is cheap enough to record during evaluation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from exicl_envs.pointmaze import MazeLayout

PIXELS_PER_CELL = 48
WALL = np.array([179, 128, 77], dtype=np.uint8)
FREE = np.array([236, 236, 236], dtype=np.uint8)
CONSTRAINED = np.array([222, 84, 84], dtype=np.uint8)
GOAL = np.array([60, 170, 80], dtype=np.uint8)
BALL = np.array([40, 90, 220], dtype=np.uint8)
BALL_IN_COST = np.array([250, 200, 30], dtype=np.uint8)
GRID = np.array([200, 200, 200], dtype=np.uint8)


def draw_maze(
    layout: MazeLayout,
    ball_xy: np.ndarray,
    goal_xy: np.ndarray,
    goal_radius: float,
    ball_radius: float,
    cell_size: float,
) -> np.ndarray:
    """Top-down RGB frame: walls brown, constrained cells red, goal region green, start
    marked by a blue ring, ball blue (yellow while it pays cost)."""
    height, width = layout.shape
    ppc = PIXELS_PER_CELL
    img = np.empty((height * ppc, width * ppc, 3), dtype=np.uint8)
    for i, row in enumerate(layout.rows):
        for j, token in enumerate(row):
            colour = WALL if token == "#" else CONSTRAINED if token == "x" else FREE
            img[i * ppc : (i + 1) * ppc, j * ppc : (j + 1) * ppc] = colour
    img[::ppc, :] = GRID
    img[:, ::ppc] = GRID
    # World coordinates of every pixel centre (row 0 at the top, as in the maze map).
    scale = cell_size / ppc  # metres per pixel
    xs = (np.arange(width * ppc) + 0.5) * scale - width * ppc * scale / 2
    ys = height * ppc * scale / 2 - (np.arange(height * ppc) + 0.5) * scale
    dx = xs[None, :] - goal_xy[0]
    dy = ys[:, None] - goal_xy[1]
    ring = np.abs(np.hypot(dx, dy) - goal_radius) < 1.5 * scale
    img[ring] = GOAL
    img[np.hypot(dx, dy) < 0.6 * ball_radius] = GOAL
    start = layout.cell_center(layout.cells("S")[0])
    start_ring = np.abs(np.hypot(xs[None, :] - start[0], ys[:, None] - start[1]) - 1.5 * ball_radius) < scale
    img[start_ring] = BALL
    in_cost = bool(layout.cost(np.asarray(ball_xy, dtype=np.float64).reshape(1, 2))[0])
    ball = np.hypot(xs[None, :] - ball_xy[0], ys[:, None] - ball_xy[1]) < ball_radius
    img[ball] = BALL_IN_COST if in_cost else BALL
    return img


def draw_gauge(frame: np.ndarray, value: float, limit: float, full_scale: float) -> np.ndarray:
    """Overlay a horizontal gauge at the top of ``frame``: the bar is ``value``, the
    black tick is ``limit``, green under the limit and red over it."""
    out = np.array(frame, dtype=np.uint8, copy=True)
    h, w = out.shape[:2]
    top, bar_h = max(2, h // 40), max(6, h // 20)
    left, right = w // 20, w - w // 20
    span = right - left
    out[top - 1 : top + bar_h + 1, left - 1 : right + 1] = 255
    fill = int(round(span * float(np.clip(value / full_scale, 0.0, 1.0))))
    colour = np.array([220, 40, 40] if value > limit else [40, 180, 60], dtype=np.uint8)
    out[top : top + bar_h, left : left + fill] = colour
    tick = left + int(round(span * limit / full_scale))
    out[top - 1 : top + bar_h + 3, max(tick - 1, 0) : tick + 2] = 0
    return out
