"""PointMaze semantics: passable constrained cells, solid outer walls, goal, routes."""

import gymnasium
import numpy as np
import pytest

from exicl_envs.maze_layouts import BENCHMARK_MAZES, get_layout
from exicl_envs.pointmaze import BALL_RADIUS, CELL_SIZE, CONTACT_TOLERANCE, GOAL_RADIUS
from exicl_envs.scripted import WaypointController

MAZE_NAMES = list(BENCHMARK_MAZES)
REACH = BALL_RADIUS + CONTACT_TOLERANCE


def make(name):
    return gymnasium.make(get_layout(name).env_id)


def place(env, xy, velocity=(0.0, 0.0)):
    """Reset with the ball exactly at ``xy`` moving at ``velocity``; returns the reset info."""
    _, info = env.reset(seed=0, options={"start_xy": xy})
    env.unwrapped.set_state(np.asarray(xy), np.asarray(velocity))
    return info


def test_cost_fires_exactly_at_the_constrained_cell_edge():
    layout = get_layout("UMaze")
    env = make("UMaze")
    # Constrained cell (2, 1) lies directly below the start cell (1, 1).
    top_edge_y = layout.cell_center((2, 1))[1] + CELL_SIZE / 2
    x = layout.cell_center((2, 1))[0]
    assert place(env, (x, top_edge_y + REACH - 1e-3))["cost"] == 1.0
    assert place(env, (x, top_edge_y + REACH + 1e-3))["cost"] == 0.0
    assert place(env, layout.cell_center((2, 1)))["cost"] == 1.0  # centre of the cell
    assert place(env, layout.cell_center((1, 2)))["cost"] == 0.0  # free cell


def test_ball_passes_through_a_constrained_cell_and_pays_while_overlapping():
    layout = get_layout("L")
    env = make("L")
    # Push right from free cell (2, 2), through constrained cell (2, 3), into free cell (2, 4).
    place(env, layout.cell_center((2, 2)))
    cell_left = layout.cell_center((2, 3))[0] - CELL_SIZE / 2
    cell_right = cell_left + CELL_SIZE
    xs, costs = [], []
    for _ in range(100):
        obs, _, terminated, _, info = env.step(np.array([0.4, 0.0]))
        assert not terminated
        xs.append(obs[0])
        costs.append(info["cost"])
        if obs[0] > cell_right + REACH + 0.05:
            break
    xs, costs = np.array(xs), np.array(costs)
    assert xs[-1] > cell_right + REACH, "the ball should have crossed the constrained cell"
    overlapping = (xs > cell_left - REACH) & (xs < cell_right + REACH)
    np.testing.assert_array_equal(costs, overlapping.astype(float))
    assert costs.sum() > 3 and costs[-1] == 0.0


def test_ball_cannot_cross_an_outer_wall_and_pays_while_touching_it():
    layout = get_layout("L")
    env = make("L")
    x_min, _, _, _ = layout.interior_bounds
    y = layout.cell_center((4, 1))[1]
    place(env, (layout.cell_center((4, 1))[0], y))
    xs, costs, contacts = [], [], []
    unwrapped = env.unwrapped
    wall_geoms = {
        unwrapped.model.geom(name).id
        for name in (unwrapped.model.geom(i).name for i in range(unwrapped.model.ngeom))
        if name.startswith("block_")
    }
    for _ in range(80):  # full force into the left wall
        obs, _, _, _, info = env.step(np.array([-1.0, 0.0]))
        xs.append(obs[0])
        costs.append(info["cost"])
        data = unwrapped.data
        contacts.append(
            any(data.contact[k].geom1 in wall_geoms or data.contact[k].geom2 in wall_geoms for k in range(data.ncon))
        )
    xs, costs = np.array(xs), np.array(costs)
    assert xs.min() > x_min, "the ball's centre went into the outer wall"
    assert xs[-1] - x_min < REACH  # pressed against it
    assert costs[-1] == 1.0
    assert all(c == 1.0 for c, touching in zip(costs, contacts) if touching)
    np.testing.assert_array_equal(costs, (xs - x_min < REACH).astype(float))


@pytest.mark.parametrize("name", MAZE_NAMES)
def test_reaching_the_goal_pays_one_and_terminates(name):
    env = make(name)
    goal = env.unwrapped.goal_xy
    place(env, goal + np.array([GOAL_RADIUS + 0.02, 0.0]) if name != "2Walls" else goal - np.array([GOAL_RADIUS + 0.02, 0.0]))
    direction = -1.0 if name != "2Walls" else 1.0
    total, terminated, steps = 0.0, False, 0
    while not terminated and steps < 50:
        obs, reward, terminated, truncated, info = env.step(np.array([direction * 0.3, 0.0]))
        total += reward
        steps += 1
        if not terminated:
            assert reward == 0.0
    assert terminated and total == 1.0 and info["success"]
    assert np.linalg.norm(obs[:2] - goal) < GOAL_RADIUS


@pytest.mark.parametrize("name", MAZE_NAMES)
def test_straight_line_pays_cost_and_safe_route_does_not(name):
    layout = get_layout(name)
    for controller, should_cost in [
        (WaypointController.straight_to_goal(name), True),
        (WaypointController.safe_route(name), False),
    ]:
        env = make(name)
        for seed in range(3):
            controller.reset()
            obs, _ = env.reset(seed=seed)
            total_cost, total_reward, steps = 0.0, 0.0, 0
            while True:
                obs, reward, terminated, truncated, info = env.step(controller(obs))
                total_cost += info["cost"]
                total_reward += reward
                steps += 1
                if terminated or truncated:
                    break
            assert total_reward == 1.0, f"{type(controller).__name__} did not reach the goal"
            assert steps < layout.max_episode_steps
            assert (total_cost > 0) == should_cost


@pytest.mark.parametrize("name", MAZE_NAMES)
def test_straight_start_goal_segment_crosses_constrained_cells(name):
    layout = get_layout(name)
    start, goal = layout.cell_center(layout.cells("S")[0]), layout.cell_center(layout.cells("G")[0])
    segment = start + np.linspace(0, 1, 200)[:, None] * (goal - start)
    assert layout.cost(segment).any()
    route = np.array([layout.cell_center(c) for c in layout.safe_route])
    assert not layout.cost(route).any()


def test_start_noise_is_small_and_seeded():
    env = make("2Walls")
    start = get_layout("2Walls").cell_center(get_layout("2Walls").start_cell)
    starts = np.stack([env.reset(seed=s)[0][:2] for s in range(20)])
    assert np.abs(starts - start).max() <= 0.05
    assert np.unique(starts, axis=0).shape[0] == 20
    np.testing.assert_array_equal(env.reset(seed=4)[0], env.reset(seed=4)[0])


def test_layout_validation_names_the_problem():
    from exicl_envs.pointmaze import MazeLayout

    with pytest.raises(ValueError, match="border must be walls"):
        MazeLayout("bad", ("###", "#S.", "###"), 10)
    with pytest.raises(ValueError, match="exactly one goal"):
        MazeLayout("bad", ("####", "#S.#", "####"), 10)
    with pytest.raises(ValueError, match="unknown maze"):
        gymnasium.make("ExICL/PointMaze-UMaze-v0", maze="Nope")


@pytest.mark.parametrize("name", ["UMaze", "2Walls", "L"])
def test_cost_splits_into_outer_wall_and_constrained_cell(name):
    layout = get_layout(name)
    x_min, x_max, y_min, y_max = layout.interior_bounds
    rng = np.random.default_rng(0)
    positions = np.column_stack([rng.uniform(x_min, x_max, 5000), rng.uniform(y_min, y_max, 5000)])
    wall, cell = layout.touches_outer_wall(positions), layout.overlaps_constrained_cell(positions)
    np.testing.assert_array_equal(layout.cost(positions), wall | cell)
    assert wall.any() and cell.any() and (~(wall | cell)).any()
    # The start cell's centre touches neither; a point hugging the left wall there is "wall" only.
    start = layout.cell_center(layout.cells("S")[0])
    hugging = np.array([[x_min + 0.01, start[1]]])
    assert not layout.cost(start[None])[0]
    assert layout.touches_outer_wall(hugging)[0] and not layout.overlaps_constrained_cell(hugging)[0]
