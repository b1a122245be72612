"""A training-only bonus on forward speed, for the locomotion experts.

Upright, the Ant expert trained on the plain ankle damper walks at about 2 m/s and scores 2290-2430, short of
the 2500 target (``results/ant_gait.md``); continued training at the env's own reward
did not make it faster. Adding ``weight * x_velocity`` to every step's reward makes
speed worth more relative to the control cost. Like the other shaping, it only
*produces* demonstrations: datasets record the env's reward.
"""

from __future__ import annotations

import gymnasium


class ForwardBonus(gymnasium.Wrapper):
    """reward += weight * info["x_velocity"] on every step (MuJoCo locomotion envs report it)."""

    def __init__(self, env: gymnasium.Env, weight: float) -> None:
        super().__init__(env)
        if weight < 0:
            raise ValueError(f"forward bonus weight must be >= 0, got {weight}")
        self.weight = weight

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "x_velocity" not in info:
            raise KeyError(f"ForwardBonus needs info['x_velocity'], which {self.env.spec.id if self.env.spec else self.env} does not report")
        reward = float(reward) + self.weight * float(info["x_velocity"])
        return obs, reward, terminated, truncated, info
