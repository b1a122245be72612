import os
os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering for the render tests

import exicl_envs  # noqa: E402,F401  (registers the ExICL ids)
