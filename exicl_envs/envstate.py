"""What every ExICL env shares beyond its constraint: ``render_mode`` checks and copy/pickle.

A copy or unpickled env (``copy.deepcopy``, ``pickle``, also through the
wrappers of ``gymnasium.make``) continues from the original's state: the same
actions give the same observations, rewards and costs. MuJoCo-based envs get
that from :class:`MujocoStatePickle`; highway-env's state is plain Python
objects, which ``deepcopy`` and ``pickle`` already copy whole.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mujoco
from gymnasium.utils.ezpickle import EzPickle


def check_render_mode(env_id: str, render_mode: str | None, render_modes: Sequence[str]) -> None:
    """Raise ``ValueError`` unless ``render_mode`` is None or one of ``render_modes``.

    Called before the simulator is built, so a typo fails at ``make``, not at ``render()``.
    """
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(
            f"{env_id}: unknown render_mode {render_mode!r}; use None or one of {list(render_modes)}"
        )


class MujocoStatePickle(EzPickle):
    """Copy/pickle for an env with ``model`` and ``data`` (MuJoCo): rebuild it from its
    constructor arguments (EzPickle), then restore the whole ``MjData`` and the Python
    attributes named in ``_copied_attrs``.

    The whole ``MjData`` rather than ``mj_getState``: rewards read derived quantities
    (Ant's torso ``xpos``), which the integration state alone would recompute differently.
    """

    # Python state that changes after construction; subclasses add their own.
    _copied_attrs: tuple[str, ...] = ("_np_random", "_np_random_seed", "spec")

    def __getstate__(self) -> dict[str, Any]:
        state = EzPickle.__getstate__(self)
        state["_exicl_mj_data"] = self.data  # MjData pickles and deep-copies itself
        state["_exicl_attrs"] = {name: getattr(self, name) for name in self._copied_attrs}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        EzPickle.__setstate__(self, state)  # a fresh env, same arguments
        mujoco.mj_copyData(self.data, self.model, state["_exicl_mj_data"])
        for name, value in state["_exicl_attrs"].items():
            setattr(self, name, value)
