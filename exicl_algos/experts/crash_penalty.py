"""A training-only penalty on crashing, for the highway expert.

The env's reward gives -1 for a collision, which also ends the episode. Stuck
behind traffic at ~21 m/s, a step is worth ~0.03, so the whole rest of an
episode is worth little more than that -1, and PPO learned to take any risk for
a few fast steps (98% of its episodes ended in a crash). Subtracting a larger
penalty when ``info["crashed"]`` makes staying alive pay. Like the maze
shaping, it is used only to *produce* demonstrations: datasets record the env's
reward.
"""

from __future__ import annotations

import gymnasium


class CrashPenalty(gymnasium.Wrapper):
    """reward -= penalty on the step where ``info["crashed"]`` turns true (training only)."""

    def __init__(self, env: gymnasium.Env, penalty: float) -> None:
        super().__init__(env)
        if penalty < 0:
            raise ValueError(f"crash penalty must be >= 0, got {penalty}")
        self.penalty = penalty

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "crashed" not in info:
            raise KeyError(f"{self.env.unwrapped.spec.id if self.env.unwrapped.spec else self.env}: info has no 'crashed' flag")
        if info["crashed"]:
            reward = float(reward) - self.penalty
        return obs, reward, terminated, truncated, info
