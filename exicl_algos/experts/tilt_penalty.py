"""A training-only penalty on the Ant torso's tilt.

Paying the alive bonus only while the torso points up (``upright_bonus.py``) cut the
damper-trained expert's flips from 5 to 3-4 of 10 episodes, no further: that bonus says
nothing until the Ant is already past 90 degrees, too late to learn what led there.
This penalty grows with the tilt on every step, ``weight * (1 - z)`` with z the up
axis' world z component (0 upright, ``weight`` on its side, ``2 * weight`` on its
back), so leaning toward a flip costs before the flip happens. Like the other
shaping, it only *produces* demonstrations: datasets record the env's reward.
"""

from __future__ import annotations

import gymnasium

from exicl_algos.experts.upright_bonus import require_ant_observation, torso_up_z


class TiltPenalty(gymnasium.Wrapper):
    """reward -= weight * (1 - z) on every step, z the Ant torso's up axis (1 upright, -1 on its back)."""

    def __init__(self, env: gymnasium.Env, weight: float) -> None:
        super().__init__(env)
        if weight < 0:
            raise ValueError(f"tilt penalty weight must be >= 0, got {weight}")
        require_ant_observation(env, "TiltPenalty")
        self.weight = weight

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        reward = float(reward) - self.weight * (1.0 - torso_up_z(obs))
        return obs, reward, terminated, truncated, info
