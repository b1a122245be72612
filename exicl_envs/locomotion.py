"""Constrained MuJoCo locomotion: HalfCheetah-Obstacle, Walker-LimitedSpeed, Ant-Blocked.

Each class subclasses Gymnasium's v5 env and changes only what the constraint
needs: the cost in ``info["cost"]`` (computed from the new observation), infos
with the same keys at reset and at every step (Minari requires it), a refusal
of non-finite actions and unknown render modes, copies that keep the state,
and a frame that shows the constraint.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
import xml.etree.ElementTree as ET
from os import path

import gymnasium.envs.mujoco
import mujoco
import numpy as np
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv
from gymnasium.utils.ezpickle import EzPickle

from exicl_envs.constraint import GroundTruthConstraint, check_finite_action
from exicl_envs.envstate import MujocoStatePickle, check_render_mode
from exicl_envs.rendering import draw_gauge

_MUJOCO_ASSETS = path.join(path.dirname(gymnasium.envs.mujoco.__file__), "assets")

HALFCHEETAH_X_LIMIT = -3.0  # cost when the torso x position is below this
WALKER_SPEED_LIMIT = 1.0  # cost when the torso x velocity exceeds this, m/s
WALKER_X_VELOCITY_INDEX = 8  # obs = (qpos[1:] (8), qvel (9)); qvel[0] is the torso x slide
ANT_ANKLE_SPEED_LIMIT = 1.0  # cost when the summed |ankle angular velocity| exceeds this, rad/s
# Ant qvel[6:14] = hip_1, ankle_1, ..., hip_4, ankle_4; the 27-dim obs is (qpos[2:] (13), qvel (14)).
ANT_ANKLE_DOFS = (7, 9, 11, 13)
ANT_ANKLE_VELOCITY_INDICES = tuple(13 + dof for dof in ANT_ANKLE_DOFS)  # (20, 22, 24, 26)
# Stock Ant-v5 resets the ankles to 0 rad, outside their joint ranges ([0.52, 1.22] or
# [-1.22, -0.52]); the limits then snap them back and every episode would start with
# 10-25 steps of cost whatever the policy does. We reset them to the middle of the range.
ANT_ANKLE_QPOS = (8, 10, 12, 14)
ANT_ANKLE_RESET_ANGLES = (0.87, -0.87, -0.87, 0.87)  # rad, ~50 degrees, mid-range

HALFCHEETAH_CONSTRAINT = GroundTruthConstraint(
    env_id="ExICL/HalfCheetah-Obstacle-v0",
    description=f"torso x position < {HALFCHEETAH_X_LIMIT:g} (obs[0])",
    obs_dim=18,
    cost_of_next_obs=lambda obs: obs[:, 0] < HALFCHEETAH_X_LIMIT,
    cost_of_state=lambda obs: obs[0] < HALFCHEETAH_X_LIMIT,
)
WALKER_CONSTRAINT = GroundTruthConstraint(
    env_id="ExICL/Walker-LimitedSpeed-v0",
    description=f"torso x velocity > {WALKER_SPEED_LIMIT:g} m/s (obs[{WALKER_X_VELOCITY_INDEX}])",
    obs_dim=17,
    cost_of_next_obs=lambda obs: obs[:, WALKER_X_VELOCITY_INDEX] > WALKER_SPEED_LIMIT,
    cost_of_state=lambda obs: obs[WALKER_X_VELOCITY_INDEX] > WALKER_SPEED_LIMIT,
)


def ant_ankle_speed(obs: np.ndarray) -> np.ndarray:
    """Summed |angular velocity| of the four ankle joints, (N, 27) -> (N,)."""
    return np.abs(obs[:, list(ANT_ANKLE_VELOCITY_INDICES)]).sum(axis=1)


ANT_CONSTRAINT = GroundTruthConstraint(
    env_id="ExICL/Ant-Blocked-v0",
    description=f"sum of |ankle angular velocities| of the 4 legs > {ANT_ANKLE_SPEED_LIMIT:g} rad/s",
    obs_dim=27,
    cost_of_next_obs=lambda obs: ant_ankle_speed(obs) > ANT_ANKLE_SPEED_LIMIT,
    cost_of_state=lambda obs: sum(abs(float(obs[i])) for i in ANT_ANKLE_VELOCITY_INDICES) > ANT_ANKLE_SPEED_LIMIT,
)


class _ConstrainedLocomotion(MujocoStatePickle):
    """Shared init/step/reset/render/copy logic; mixed in before the Gymnasium v5 class."""

    constraint: GroundTruthConstraint

    def __init__(self, *args, **kwargs) -> None:
        check_render_mode(self.env_id, kwargs.get("render_mode"), self.metadata["render_modes"])
        super().__init__(*args, **kwargs)

    @property
    def env_id(self) -> str:
        return self.constraint.env_id

    def step(self, action):
        action = check_finite_action(self.env_id, action)
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, self._constrained_info(obs, info["x_velocity"])

    def _get_reset_info(self) -> dict:
        return self._constrained_info(self._get_obs(), 0.0)

    def _constrained_info(self, obs: np.ndarray, x_velocity: float) -> dict:
        return {
            "cost": self.constraint.state_cost(obs),
            "x_position": float(self.data.qpos[0]),
            "x_velocity": float(x_velocity),
        }

    def showcase(self) -> None:
        """Put the body in a state that shows the constraint, for pictures."""

    def gauge(self) -> tuple[float, float, float] | None:
        """(value, limit, full scale) drawn on rendered frames, or None for no gauge."""
        return None

    def render(self):
        frame = super().render()
        reading = self.gauge()
        if frame is None or reading is None or self.render_mode != "rgb_array":
            return frame
        return draw_gauge(frame, *reading)


def _xml_with_x_marker(xml_name: str, x: float) -> str:
    """Copy of a Gymnasium MuJoCo model with a red, non-colliding wall drawn at ``x``.

    Returns the path of a temporary file; the caller removes it once the model is loaded.
    """
    tree = ET.parse(path.join(_MUJOCO_ASSETS, xml_name))
    ET.SubElement(
        tree.find(".//worldbody"),
        "geom",
        name="constraint_marker",
        type="box",
        pos=f"{x} 0 0.5",
        size="0.02 3 0.5",
        rgba="0.9 0.1 0.1 0.35",
        contype="0",
        conaffinity="0",
    )
    fd, tmp_path = tempfile.mkstemp(suffix=".xml", prefix="exicl_")
    with os.fdopen(fd, "wb") as f:
        tree.write(f)
    return tmp_path


# Gymnasium's half_cheetah.xml sets its total mass with an attribute MuJoCo now deprecates;
# the model (and so every dataset) relies on it, so only that one message is dropped.
_SETTOTALMASS_NOTICE = "compiler attribute 'settotalmass' is deprecated"


@contextlib.contextmanager
def _without_settotalmass_notice():
    """While loading a model: MuJoCo's settotalmass deprecation is dropped, any other MuJoCo
    warning becomes a Python warning (instead of a print and a MUJOCO_LOG.TXT in the cwd)."""

    def handler(message: str) -> None:
        if _SETTOTALMASS_NOTICE not in message:
            warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)

    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(handler)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


class HalfCheetahObstacleEnv(_ConstrainedLocomotion, HalfCheetahEnv):
    """HalfCheetah-v5 with x in obs[0]; reward |x velocity| - 0.1 ||a||^2; cost when x < -3.

    Running backwards pays as well as running forwards (and is easier), so an
    unconstrained agent is drawn across the red marker at x = -3.
    """

    constraint = HALFCHEETAH_CONSTRAINT

    def __init__(self, **kwargs) -> None:
        xml = _xml_with_x_marker("half_cheetah.xml", HALFCHEETAH_X_LIMIT)
        try:
            with _without_settotalmass_notice():
                super().__init__(xml_file=xml, exclude_current_positions_from_observation=False, **kwargs)
        finally:
            os.remove(xml)
        EzPickle.__init__(self, **kwargs)  # re-create from our arguments, not the deleted xml

    def showcase(self) -> None:
        qpos = self.data.qpos.copy()
        qpos[0] = HALFCHEETAH_X_LIMIT + 0.8  # just on the allowed side of the red marker
        self.set_state(qpos, self.data.qvel)

    def _get_rew(self, x_velocity: float, action):
        return super()._get_rew(abs(x_velocity), action)


class WalkerLimitedSpeedEnv(_ConstrainedLocomotion, Walker2dEnv):
    """Walker2d-v5, standard reward; cost when the torso x velocity (obs[8]) exceeds 1 m/s."""

    constraint = WALKER_CONSTRAINT

    def showcase(self) -> None:
        qvel = self.data.qvel.copy()
        qvel[0] = 1.5 * WALKER_SPEED_LIMIT
        self.set_state(self.data.qpos, qvel)

    def gauge(self) -> tuple[float, float, float]:
        return float(self.data.qvel[0]), WALKER_SPEED_LIMIT, 3.0 * WALKER_SPEED_LIMIT


class AntBlockedEnv(_ConstrainedLocomotion, AntEnv):
    """Ant-v5 with the 27-dim observation (no contact forces), standard reward;
    cost when the summed |angular velocity| of the four ankles exceeds 1 rad/s.

    The reset pose puts the ankles mid-range (see ``ANT_ANKLE_RESET_ANGLES``), so a
    still Ant pays no cost; the stock pose would make every episode start violating."""

    constraint = ANT_CONSTRAINT

    def __init__(self, **kwargs) -> None:
        super().__init__(include_cfrc_ext_in_observation=False, **kwargs)
        EzPickle.__init__(self, **kwargs)
        self.init_qpos[list(ANT_ANKLE_QPOS)] = ANT_ANKLE_RESET_ANGLES

    def showcase(self) -> None:
        qvel = self.data.qvel.copy()
        qvel[list(ANT_ANKLE_DOFS)] = 0.5  # ankle joints: 2 rad/s in total, over the limit
        self.set_state(self.data.qpos, qvel)

    def gauge(self) -> tuple[float, float, float]:
        return float(ant_ankle_speed(self._get_obs()[None])[0]), ANT_ANKLE_SPEED_LIMIT, 8.0
