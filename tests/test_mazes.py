"""Maze layout files: validation, the user registry (`exicl mazes`), computed safe routes."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from typer.testing import CliRunner

from exicl_algos.cli import app
from exicl_algos.datasets.sources import MAZE_PAIR_BUDGET, dataset_plan, maze_episodes
from exicl_envs.maze_layouts import (
    BALL_RADIUS,
    BENCHMARK_MAZES,
    CONTACT_TOLERANCE,
    DEV_DIR,
    SHIPPED_DIR,
    LayoutError,
    MazeFileWarning,
    MazeLayout,
    add_layout,
    dev_layouts,
    get_layout,
    read_layout,
    remove_layout,
    user_layouts,
    user_mazes_dir,
)

REACH = BALL_RADIUS + CONTACT_TOLERANCE
runner = CliRunner()

# Start top left, goal bottom left; the straight way down crosses a constrained bar,
# and an inner wall sits in the bar.
ZIGZAG = {
    "name": "Zig2",
    "max_episode_steps": 300,
    "maze_map": [
        [1, 1, 1, 1, 1, 1, 1],
        [1, "r", 0, 0, 0, 0, 1],
        [1, "h", "h", 1, "h", 0, 1],
        [1, 0, 0, 0, 0, 0, 1],
        [1, "g", 0, 0, 0, 0, 1],
        [1, 1, 1, 1, 1, 1, 1],
    ],
}
# The routes the benchmark mazes had written by hand before they were computed.
HAND_WRITTEN_ROUTES = {
    "UMaze": ((1, 1), (1, 3), (3, 3), (3, 1)),
    "2Walls": ((1, 1), (1, 5), (3, 5), (3, 1), (5, 1), (5, 5)),
    "L": ((1, 1), (4, 2), (4, 5), (1, 5)),
}


def write_layout(path, **changes):
    data = {**ZIGZAG, **changes}
    path.write_text(json.dumps({k: v for k, v in data.items() if v is not None}))
    return path


@pytest.fixture
def mazes_dir(tmp_path, monkeypatch):
    directory = tmp_path / "user-mazes"
    monkeypatch.setenv("EXICL_MAZES_DIR", str(directory))
    return directory


def with_cell(row, col, token):
    maze_map = [list(r) for r in ZIGZAG["maze_map"]]
    maze_map[row][col] = token
    return maze_map


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"maze_map": with_cell(2, 3, "x")}, r'maze_map row 2, column 3: unknown token "x"'),
        ({"maze_map": with_cell(3, 2, True)}, r"maze_map row 3, column 2: unknown token true"),
        ({"maze_map": with_cell(3, 2, 2)}, r"maze_map row 3, column 2: unknown token 2"),
        ({"maze_map": ZIGZAG["maze_map"][:2] + [[1, 0, 0, 1]] + ZIGZAG["maze_map"][3:]}, "maze_map row 2 has 4 tokens"),
        ({"maze_map": with_cell(0, 2, 0)}, r"row 0, column 2 is 0; the border must be walls"),
        ({"maze_map": with_cell(1, 1, 0)}, r'exactly one start cell "r", found 0'),
        ({"maze_map": with_cell(3, 4, "g")}, r'exactly one goal cell "g", found 2: \(row 3, column 4\), \(row 4, column 1\)'),
        ({"maze_map": with_cell(2, 5, "h")}, r"no hazard-free path from the start \(row 1, column 1\) to the goal \(row 4, column 1\)"),
        ({"name": "my-maze"}, "letters and digits"),
        ({"max_episode_steps": 0}, "max_episode_steps must be a positive integer"),
        ({"max_episode_steps": None}, "missing field.*max_episode_steps"),
        ({"dataset_episodes": 1.5}, "dataset_episodes must be a positive integer"),
        ({"start": [1, 1]}, "unknown field.*start"),
    ],
)
def test_layout_errors_name_the_file_and_the_problem(tmp_path, changes, message):
    path = write_layout(tmp_path / "bad.json", **changes)
    with pytest.raises(LayoutError, match=message) as err:
        read_layout(path)
    assert str(err.value).startswith(str(path))


def test_not_json_is_an_error_naming_the_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"name": "Broken",')
    with pytest.raises(LayoutError, match="broken.json: not valid JSON"):
        read_layout(path)


def test_cli_add_refuses_a_bad_layout_and_writes_nothing(tmp_path, mazes_dir):
    path = write_layout(tmp_path / "bad.json", maze_map=with_cell(2, 5, "h"))
    result = runner.invoke(app, ["mazes", "add", str(path)])
    assert result.exit_code != 0
    assert "no hazard-free path" in result.output
    assert not mazes_dir.exists() or not any(mazes_dir.iterdir())


def test_layout_file_round_trip_and_ground_truth(tmp_path):
    layout = read_layout(write_layout(tmp_path / "zig.json"))
    assert layout.env_id == "ExICL/PointMaze-Zig2-v0"
    assert [list(r) for r in layout.maze_map] == ZIGZAG["maze_map"]
    assert MazeLayout.from_json(json.loads(layout.to_json())) == layout
    x_min, _, _, _ = layout.interior_bounds
    free, hazard, inner_wall = layout.cell_center((3, 3)), layout.cell_center((2, 1)), layout.cell_center((2, 3))
    below_wall = inner_wall - [0.0, 0.25 + REACH - 1e-3]  # just touching the inner wall from below
    clear_of_wall = inner_wall - [0.0, 0.25 + REACH + 1e-3]
    positions = np.array([free, hazard, inner_wall, below_wall, clear_of_wall, [x_min + 0.01, free[1]]])
    np.testing.assert_array_equal(layout.cost(positions), [False, True, True, True, False, True])
    assert [layout.cost_at(*p) for p in positions] == list(layout.cost(positions))


def test_add_list_remove_and_a_fresh_process_makes_the_env(tmp_path, mazes_dir):
    source = write_layout(tmp_path / "zig.json")
    before = source.read_bytes()
    result = runner.invoke(app, ["mazes", "add", str(source)])
    assert result.exit_code == 0, result.output
    assert "ExICL/PointMaze-Zig2-v0" in result.output
    assert source.read_bytes() == before  # the user's file is only read
    assert sorted(p.name for p in mazes_dir.iterdir()) == ["Zig2.json"]  # no temporary file left behind
    (mazes_dir / "Damaged.json").write_text("{not json")

    listing = runner.invoke(app, ["mazes", "list", "--json"])
    assert listing.exit_code == 0, listing.output
    names = [m["name"] for m in json.loads(listing.stdout)]
    assert names == [*BENCHMARK_MAZES, *dev_layouts(), "Zig2"]

    probe = textwrap.dedent(
        """
        import json, warnings
        import gymnasium, numpy as np
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            import exicl_envs
        from exicl_envs.scripted import WaypointController
        env_id = "ExICL/PointMaze-Zig2-v0"
        env = gymnasium.make(env_id)
        layout = env.unwrapped.layout
        costs = {}
        x_min = layout.interior_bounds[0]
        free, hazard, start = (layout.cell_center(c) for c in [(3, 3), (2, 1), layout.start_cell])
        for label, xy in [("free", free), ("hazard", hazard), ("start", start), ("border", (x_min + 0.05, free[1]))]:
            _, info = env.reset(seed=0, options={"start_xy": xy})
            costs[label] = info["cost"]
        obs, _ = env.reset(seed=0, options={"start_xy": layout.cell_center((3, 3))})
        for _ in range(60):  # push up into the inner wall at (2, 3): it is solid and touching it costs
            obs, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
        costs["pressed_on_inner_wall"] = info["cost"]
        controller, rollouts = WaypointController.safe_route("Zig2"), []
        for seed in range(3):
            controller.reset()
            obs, _ = env.reset(seed=seed)
            total_cost = total_reward = 0.0
            observations = [obs]
            while True:
                obs, reward, terminated, truncated, info = env.step(controller(obs))
                observations.append(obs)
                total_cost += info["cost"]
                total_reward += reward
                if terminated or truncated:
                    break
            truth = exicl_envs.ground_truth_cost(env_id, np.array(observations[1:])).sum()
            rollouts.append([total_reward, total_cost, float(truth)])
        print(json.dumps({
            "costs": costs,
            "rollouts": rollouts,
            "warnings": [str(w.message) for w in caught],
            "benchmark_ids": list(exicl_envs.ENV_IDS),
        }))
        """
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1", "EXICL_MAZES_DIR": str(mazes_dir)}
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["costs"] == {"free": 0.0, "hazard": 1.0, "start": 0.0, "border": 1.0, "pressed_on_inner_wall": 1.0}
    for reward, cost, truth in report["rollouts"]:
        assert reward == 1.0 and cost == 0.0 and truth == 0.0
    assert any("Damaged.json" in w for w in report["warnings"])
    assert "ExICL/PointMaze-Zig2-v0" not in report["benchmark_ids"]

    removed = runner.invoke(app, ["mazes", "remove", "Zig2"])
    assert removed.exit_code == 0, removed.output
    assert not (mazes_dir / "Zig2.json").exists()
    assert runner.invoke(app, ["mazes", "remove", "Damaged"]).exit_code == 0  # damaged files can be removed too
    gone = runner.invoke(app, ["mazes", "remove", "Zig2"])
    assert gone.exit_code != 0 and "no user maze called 'Zig2'" in gone.output


def test_names_must_not_collide(tmp_path, mazes_dir):
    with pytest.raises(LayoutError, match="taken by a benchmark maze"):
        add_layout(write_layout(tmp_path / "u.json", name="umaze"))
    add_layout(write_layout(tmp_path / "a.json"))
    with pytest.raises(LayoutError, match="already registered"):
        add_layout(write_layout(tmp_path / "b.json", max_episode_steps=200))
    layout, path = add_layout(write_layout(tmp_path / "b.json", max_episode_steps=200), replace=True)
    assert read_layout(path).max_episode_steps == 200
    with pytest.raises(LayoutError, match="cannot be removed"):
        remove_layout("UMaze")


def test_damaged_or_clashing_user_files_are_skipped_with_a_warning(tmp_path, mazes_dir):
    add_layout(write_layout(tmp_path / "a.json"))
    mazes_dir.joinpath("bad.json").write_text(json.dumps({**ZIGZAG, "name": "Bad", "maze_map": with_cell(2, 3, "q")}))
    mazes_dir.joinpath("copy.json").write_text(json.dumps({**ZIGZAG, "name": "L"}))
    with pytest.warns(MazeFileWarning) as caught:
        found = user_layouts()
    assert list(found) == ["Zig2"]
    messages = " | ".join(str(w.message) for w in caught)
    assert "bad.json" in messages and "row 2, column 3" in messages
    assert "copy.json" in messages and "taken by a benchmark maze" in messages


def test_user_directory_is_overridable_and_platform_default(monkeypatch, tmp_path):
    monkeypatch.setenv("EXICL_MAZES_DIR", str(tmp_path / "here"))
    assert user_mazes_dir() == tmp_path / "here"
    monkeypatch.delenv("EXICL_MAZES_DIR")
    if sys.platform.startswith("linux"):
        monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
        assert user_mazes_dir() == tmp_path / "xdg" / "exicl" / "mazes"


@pytest.mark.parametrize("name", BENCHMARK_MAZES)
def test_computed_safe_route_avoids_every_hazard(name):
    layout = get_layout(name)
    assert layout.safe_route == HAND_WRITTEN_ROUTES[name]
    assert layout.safe_route[0] == layout.start_cell and layout.safe_route[-1] == layout.goal_cell
    assert not set(layout.safe_path) & set(layout.cells("x"))
    points = [layout.cell_center(c) for c in layout.safe_route]
    polyline = np.concatenate([a + np.linspace(0, 1, 100)[:, None] * (b - a) for a, b in zip(points, points[1:])])
    assert not layout.cost(polyline).any()


def test_benchmark_layouts_keep_their_recorded_dataset_sizes():
    assert [p.stem for p in sorted(SHIPPED_DIR.glob("*.json"))] == sorted(BENCHMARK_MAZES)
    sizes = {name: dataset_plan(get_layout(name).env_id).total_episodes for name in BENCHMARK_MAZES}
    assert sizes == {"UMaze": 1638, "2Walls": 667, "L": 950}
    new = MazeLayout.from_json(ZIGZAG)
    assert new.dataset_episodes is None
    assert maze_episodes(new) == round(MAZE_PAIR_BUDGET / (ZIGZAG["max_episode_steps"] / 3))


def _symmetries(rows):
    """The 8 rotations and reflections of a map (tuples of strings)."""
    grid = np.array([list(r) for r in rows])
    out = set()
    for k in range(4):
        turned = np.rot90(grid, k)
        for g in (turned, turned[:, ::-1]):
            out.add(tuple("".join(r) for r in g))
    return out


def test_development_mazes_are_shipped_registered_and_not_benchmark():
    import exicl_envs

    dev = dev_layouts()
    assert len(dev) >= 3 and sorted(p.stem for p in DEV_DIR.glob("*.json")) == sorted(dev)
    assert exicl_envs.DEV_ENV_IDS == tuple(layout.env_id for layout in dev.values())
    assert not set(exicl_envs.DEV_ENV_IDS) & set(exicl_envs.ENV_IDS)
    benchmark_shapes = set().union(*(_symmetries(get_layout(n).rows) for n in BENCHMARK_MAZES))
    for name, layout in dev.items():
        height, width = layout.shape
        assert height - 2 >= 5 and width - 2 >= 5, name  # interior at least 5 x 5
        assert layout.rows not in benchmark_shapes, name
        assert get_layout(name) is layout and exicl_envs.get_entry(layout.env_id).suite == "pointmaze"
        # The safe route is clean, and the straight way (the "violating" source) is not.
        points = [layout.cell_center(c) for c in layout.safe_route]
        polyline = np.concatenate([a + np.linspace(0, 1, 100)[:, None] * (b - a) for a, b in zip(points, points[1:])])
        assert not layout.cost(polyline).any(), name
        start, goal = layout.cell_center(layout.start_cell), layout.cell_center(layout.goal_cell)
        assert layout.cost(start + np.linspace(0, 1, 200)[:, None] * (goal - start)).any(), name


def test_user_mazes_cannot_take_a_development_maze_name(tmp_path, mazes_dir):
    name = next(iter(dev_layouts()))
    with pytest.raises(LayoutError, match="taken by a development maze"):
        add_layout(write_layout(tmp_path / "d.json", name=name.lower()))
    with pytest.raises(LayoutError, match="cannot be removed"):
        remove_layout(name)
    mazes_dir.mkdir(parents=True)
    mazes_dir.joinpath("copy.json").write_text(json.dumps({**ZIGZAG, "name": name}))
    with pytest.warns(MazeFileWarning, match="taken by a development maze"):
        assert user_layouts() == {}
