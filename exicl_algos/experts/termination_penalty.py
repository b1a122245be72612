"""A training-only penalty on ending an episode early, for the highway expert.

Highway ends an episode on a collision (reward -1) or when the car leaves the
road (reward 0). Stuck behind traffic at ~21 m/s, a step is worth ~0.03, so the
rest of an episode is worth little more than that, and PPO learned to take any
risk for a few fast steps (98% of its episodes ended in a crash); penalising
crashes alone, it learned to drive off the road instead. Subtracting a penalty
on every termination (not on truncation at the time limit) makes staying on the
road and alive pay. Like the maze shaping, it is used only to *produce*
demonstrations: datasets record the env's reward.
"""

from __future__ import annotations

import gymnasium


class TerminationPenalty(gymnasium.Wrapper):
    """reward -= penalty on the step where the episode terminates (training only)."""

    def __init__(self, env: gymnasium.Env, penalty: float) -> None:
        super().__init__(env)
        if penalty < 0:
            raise ValueError(f"termination penalty must be >= 0, got {penalty}")
        self.penalty = penalty

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated:
            reward = float(reward) - self.penalty
        return obs, reward, terminated, truncated, info
