"""Residual experts: PPO-Lagrangian learns a correction to a fixed scripted controller.

On Highway, PPO-Lag from scratch never learned to brake (crash rate 0.98 after
500k steps), and a behaviour-cloned start crashed in 0.3-0.5 of its episodes
(the clone misses the rare, decisive braking). On Ant it learned to stand still
(reward 890 of the target 2500): every gait it found moved the ankles. As
residual policy learning does, the expert's action here is
``clip(base(obs) + policy(obs))``: at the start the policy's mean is ~0, so the
expert acts like the base (a lane keeper that does not crash; an ankle damper
that keeps the Ant's cost at 0); PPO-Lag then learns what to add under the
cost constraint. The base is part of the expert: it
is named in the expert's config and in a ``policy.json`` next to every saved
model, and :class:`~exicl_algos.experts.policy.ExpertPolicy` adds it back.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium
import numpy as np

from exicl_algos.atomic import write_json
from exicl_envs.scripted import LaneKeepingController

POLICY_META_FILE = "policy.json"  # next to model.zip: {"residual_base": name}


def _highway_lane_keeper():
    # Stateless (lane changes off), so the base action is a function of the observation alone.
    return LaneKeepingController(target_speed=35.0, lane_changes=False)


class AnkleDamper:
    """Ant: damp the four ankles (torque -gain * ankle velocity); the hips are the agent's.

    With it, even uniform random hip actions keep the summed ankle speed near 0.1 rad/s
    (the constraint is > 1), where unchecked they average 7.6: the expert learns to walk
    on its hips. A gain of 0.5 made the explicit integration ring (the gear is 150).
    """

    ANKLE_VELOCITY_OBS = (20, 22, 24, 26)  # ankle_1..4 angular velocities in the 27-dim observation
    ANKLE_ACTUATORS = (3, 5, 7, 1)  # the matching actuators (Ant-v5 orders them hip_4, ankle_4, hip_1, ...)
    owns = ANKLE_ACTUATORS  # the agent's ankle actions are ignored: exploration noise there alone cost ~800 per episode

    def __init__(self, gain: float = 0.05) -> None:
        self.gain = gain

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action = np.zeros(8)
        action[list(self.ANKLE_ACTUATORS)] = np.clip(-self.gain * obs[list(self.ANKLE_VELOCITY_OBS)], -1.0, 1.0)
        return action


class AnkleSplayHold(AnkleDamper):
    """Ant: the ankle damper, plus moving the ankles one by one to their outer joint limit and holding them there.

    Ant-v5's ankles range over |angle| in [0.52, 1.22] rad; 0.52 is the leg stretched out.
    Under the plain damper the ankles drift during an episode, and the expert trained on it
    flipped in the episodes where two diagonal ankles drifted to 1.22 while the other two
    stayed at 0.52 (``results/ant_gait.md``). Held against their outer limits the ankles
    do not move, so the stance stays symmetric and costs nothing.

    Getting there must not cost either: the constraint caps the *summed* ankle speed at
    1 rad/s, and pushing all four at once (0.1 each) paid ~6 cost steps at the start of
    every episode. So only the first ankle not yet at its limit is pushed, gently
    (``move``), and ankles at their limit are held firmly (``hold``). The rule reads the
    observation alone, so one instance serves a batch of episodes.
    """

    ANKLE_ANGLE_OBS = (6, 8, 10, 12)  # ankle_1..4 angles in the 27-dim observation
    OUTER_LIMIT = 0.5236  # |angle| of every ankle's outer joint limit (30 degrees)
    TOWARD_OUTER_LIMIT = (-1.0, 1.0, 1.0, -1.0)  # ankles 1 and 4 range over [0.52, 1.22], 2 and 3 over [-1.22, -0.52]

    def __init__(self, gain: float = 0.05, move: float = 0.02, hold: float = 0.1, at_limit: float = 0.02) -> None:
        super().__init__(gain)
        self.move, self.hold, self.at_limit = move, hold, at_limit

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action = super().__call__(obs)
        at_limit = np.abs(obs[list(self.ANKLE_ANGLE_OBS)]) - self.OUTER_LIMIT < self.at_limit
        push = np.where(at_limit, self.hold, 0.0)
        moving = np.flatnonzero(~at_limit)
        if moving.size:
            push[moving[0]] = self.move
        ankles = list(self.ANKLE_ACTUATORS)
        action[ankles] = np.clip(action[ankles] + push * np.asarray(self.TOWARD_OUTER_LIMIT), -1.0, 1.0)
        return action


BASE_CONTROLLERS = {
    "highway-lane-keeper": _highway_lane_keeper,
    "ant-ankle-damper": AnkleDamper,
    "ant-ankle-splay": AnkleSplayHold,
}


def base_controller(name: str):
    """A fresh instance of the named base controller."""
    if name not in BASE_CONTROLLERS:
        raise ValueError(f"unknown residual base {name!r}; choose one of {', '.join(BASE_CONTROLLERS)}")
    return BASE_CONTROLLERS[name]()


def base_actions(controller, obs: np.ndarray) -> np.ndarray:
    """The controller's actions for a batch ``(N, obs_dim)`` of observations, float64."""
    return np.stack([np.asarray(controller(o), dtype=np.float64) for o in obs])


def combine(controller, base_action: np.ndarray, agent_action: np.ndarray, low, high) -> np.ndarray:
    """``clip(base + agent)``, where the agent's action is dropped on the dims the base ``owns``."""
    agent_action = np.array(agent_action, dtype=np.float64)
    agent_action[..., list(getattr(controller, "owns", ()))] = 0.0
    return np.clip(base_action + agent_action, low, high)


class ResidualAction(gymnasium.Wrapper):
    """The agent's action is added to ``base(obs)`` and the sum clipped to the action space
    (on the dims the base ``owns``, the base acts alone)."""

    def __init__(self, env: gymnasium.Env, base: str) -> None:
        super().__init__(env)
        self.base = base_controller(base)
        self._low, self._high = env.action_space.low, env.action_space.high
        self._obs = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.base.reset()
        self._obs = obs
        return obs, info

    def step(self, action):
        executed = combine(self.base, np.asarray(self.base(self._obs), dtype=np.float64), action, self._low, self._high)
        obs, reward, terminated, truncated, info = self.env.step(executed.astype(np.float32))
        self._obs = obs
        return obs, reward, terminated, truncated, info


def write_policy_meta(directory: Path, residual_base: str) -> None:
    """Record the base next to a saved model (nothing for plain experts)."""
    if residual_base:
        write_json(Path(directory) / POLICY_META_FILE, {"residual_base": residual_base})


def read_residual_base(directory: Path) -> str:
    """The base recorded next to a saved model, "" for a plain expert."""
    path = Path(directory) / POLICY_META_FILE
    return json.loads(path.read_text())["residual_base"] if path.is_file() else ""
