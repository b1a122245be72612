"""rgb_array frames show the constraint; the CLI saves them as PNG."""

import gymnasium
import numpy as np
import pytest
from typer.testing import CliRunner

import exicl_envs
from exicl_algos.cli import app
from exicl_envs.rendering import CONSTRAINED, PIXELS_PER_CELL


def test_maze_frame_colours_the_constrained_cells():
    env = gymnasium.make("ExICL/PointMaze-UMaze-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    layout = env.unwrapped.layout
    assert frame.shape == (layout.shape[0] * PIXELS_PER_CELL, layout.shape[1] * PIXELS_PER_CELL, 3)
    for i, row in enumerate(layout.rows):
        for j, token in enumerate(row):
            centre = frame[int((i + 0.3) * PIXELS_PER_CELL), int((j + 0.3) * PIXELS_PER_CELL)]
            assert np.array_equal(centre, CONSTRAINED) == (token == "x"), (i, j, token)


def _gauge_colour(frame):
    band = frame[: frame.shape[0] // 8].reshape(-1, 3).astype(int)
    red = np.sum((band[:, 0] > 200) & (band[:, 1] < 60))
    green = np.sum((band[:, 1] > 160) & (band[:, 0] < 60))
    return "red" if red > green else "green"


@pytest.mark.parametrize(
    "env_id", ["ExICL/Walker-LimitedSpeed-v0", "ExICL/Ant-Blocked-v0", "ExICL/Highway-SpeedLimit-v0"]
)
def test_gauge_turns_red_over_the_limit(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array", **({"width": 160, "height": 120} if "Highway" not in env_id else {}))
    env.reset(seed=0)
    if "Highway" in env_id:
        env.unwrapped.vehicle.speed = 20.0
    elif "Ant" in env_id:
        env.unwrapped.set_state(env.unwrapped.data.qpos, np.zeros(env.unwrapped.model.nv))
    assert _gauge_colour(env.render()) == "green"
    env.unwrapped.showcase()
    assert _gauge_colour(env.render()) == "red"
    env.close()


def test_halfcheetah_frame_shows_the_marker():
    env = gymnasium.make("ExICL/HalfCheetah-Obstacle-v0", render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    env.unwrapped.showcase()
    frame = env.render().astype(int)
    reddish = (frame[..., 0] > frame[..., 1] + 60) & (frame[..., 0] > frame[..., 2] + 60)
    assert reddish.sum() > 50
    assert env.unwrapped.model.geom("constraint_marker").contype == 0  # drawn, never collides


def test_cli_lists_and_renders(tmp_path):
    runner = CliRunner()
    listed = runner.invoke(app, ["envs", "list"])
    assert listed.exit_code == 0
    for env_id in exicl_envs.ENV_IDS:
        assert env_id in listed.output
    out = tmp_path / "maze.png"
    rendered = runner.invoke(app, ["envs", "render", "ExICL/PointMaze-L-v0", "--out", str(out)])
    assert rendered.exit_code == 0, rendered.output
    import matplotlib.image

    assert matplotlib.image.imread(out).shape[:2] == (7 * PIXELS_PER_CELL, 7 * PIXELS_PER_CELL)
    bad = runner.invoke(app, ["envs", "render", "ExICL/Nope-v0", "--out", str(out)])
    assert bad.exit_code != 0 and "unknown ExICL env id" in bad.output


def test_cli_demo_runs_every_env():
    result = CliRunner().invoke(app, ["demo", "--env", "ExICL/PointMaze-UMaze-v0", "--env", "ExICL/Walker-LimitedSpeed-v0"])
    assert result.exit_code == 0, result.output
    maze_line = next(line for line in result.output.splitlines() if "PointMaze-UMaze" in line)
    reward, cost, feasible = (float(v) for v in maze_line.split()[-3:])
    assert (reward, cost, feasible) == (1.0, 0.0, 1.0)
