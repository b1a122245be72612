import os
os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering for the render tests

import exicl_envs  # noqa: E402,F401  (registers the ExICL ids)


import pytest  # noqa: E402


@pytest.fixture()
def tiny_umaze_data(tmp_path, monkeypatch):
    """A few UMaze episodes per source (scripted expert) in a temporary Minari root."""
    from exicl_algos.datasets.build import build_env_datasets
    from exicl_envs.scripted import WaypointController

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("EXICL_NO_VERIFY", "1")  # a scaled build: the loader refuses it otherwise
    build_env_datasets(
        "ExICL/PointMaze-UMaze-v0", None, scale=0.006,
        policy_overrides={"expert": [WaypointController.safe_route("UMaze")]}, progress=False,
    )
    return "ExICL/PointMaze-UMaze-v0"
