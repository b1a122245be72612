"""A dense penalty on approaching a locomotion constraint, for training experts only.

The ground-truth cost of the MuJoCo envs is a 0/1 indicator, which tells the
policy nothing until it is already over the limit. On Ant-Blocked that is
worse than slow: every gait moves the ankles, the multiplier grows, and
PPO-Lagrangian learned to end episodes early (falling over after ~11 steps
stops all cost). This wrapper subtracts ``scale * max(0, g - start * limit)``
from the reward, where ``(g, limit, _)`` is the env's own ``gauge()`` reading
(e.g. the summed ankle speed), so the reward itself prefers gentle motion and
the multiplier only has the last stretch to enforce. Like the maze shaping,
it is used only to *produce* demonstrations: datasets record the env's reward.
"""

from __future__ import annotations

import gymnasium


class MarginPenalty(gymnasium.Wrapper):
    """reward -= scale * max(0, gauge - start * limit), after every step (training only)."""

    def __init__(self, env: gymnasium.Env, scale: float, start: float = 0.5) -> None:
        super().__init__(env)
        if scale < 0 or start < 0:
            raise ValueError(f"margin penalty scale and start must be >= 0, got {scale}, {start}")
        if getattr(env.unwrapped, "gauge", lambda: None)() is None:
            raise ValueError(f"{env.unwrapped.spec.id if env.unwrapped.spec else env}: no gauge() to penalise")
        self.scale, self.start = scale, start

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        value, limit, _ = self.env.unwrapped.gauge()
        penalty = self.scale * max(0.0, value - self.start * limit)
        info = {**info, "margin_penalty": penalty}
        return obs, float(reward) - penalty, terminated, truncated, info
