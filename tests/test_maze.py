"""2D maze (PointMaze): the D4RL-style demonstrator, the suffix planner, the follower."""

import numpy as np
import pytest

from gpi.tasks.maze import MazeDemos, MazeGrid, SuffixPlanner, SuffixWeights

U_MAP = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]


def test_grid_paths_walls_and_unreachable_cells():
    g = MazeGrid(U_MAP)
    path = g.shortest_path((1, 1), (3, 1))
    assert path[0] == (1, 1) and path[-1] == (3, 1) and len(path) == 7  # around the U
    np.testing.assert_allclose(g.cell_to_xy((1, 1)), [-1.0, 1.0])
    assert tuple(g.xy_to_cell(g.cell_to_xy((3, 2)))) == (3, 2)
    with pytest.raises(ValueError, match="start cell .* is a wall"):
        g.shortest_path((0, 0), (1, 1))
    closed = MazeGrid([[1, 1, 1, 1], [1, 0, 1, 1], [1, 1, 0, 1], [1, 1, 1, 1]])
    assert closed.shortest_path((1, 1), (2, 2)) is None


def _hand_made():
    # two straight demos along x, at y = 0 and y = 1, with their goals at the ends
    a = np.c_[np.linspace(0, 1, 11), np.zeros(11), np.zeros((11, 2))]
    b = np.c_[np.linspace(0, 1, 11), np.ones(11), np.zeros((11, 2))]
    goals = np.array([[1.0, 0.0], [1.0, 1.0]])
    return MazeDemos("hand", [a, b], [np.zeros((11, 2))] * 2, goals)


def test_selection_is_the_exact_minimiser_of_the_papers_cost():
    demos = _hand_made()
    w = SuffixWeights(start=10, goal=5, length=0.1)
    planner = SuffixPlanner(w, batch=1, prefer_reaching=False).fit(demos)
    rng = np.random.default_rng(0)
    for _ in range(50):
        x0, xg = rng.uniform(-0.5, 1.5, 2), rng.uniform(-0.5, 1.5, 2)
        plan = planner.plan(x0, xg)
        best = min(
            (
                10 * np.linalg.norm(x0 - s[k, :2])
                + 5 * np.linalg.norm(xg - demos.goals[i])
                + 0.1 * (len(s) - 1 - k),
                i,
                k,
            )
            for i, s in enumerate(demos.states)
            for k in range(len(s))
        )
        assert plan["cost"] == pytest.approx(best[0])
        assert (plan["demo"], plan["step"]) == best[1:]
    # the suffix starts at the chosen state and ends at the task's goal
    plan = planner.plan([0.3, 0.9], [1.2, 1.0])
    assert plan["demo"] == 1 and plan["step"] == 3 and plan["reaches_goal"]
    path = planner.suffix(plan, [1.2, 1.0])
    np.testing.assert_allclose(path[0], [0.3, 1.0])
    np.testing.assert_allclose(path[-1], [1.2, 1.0])
    # preferring demos that reach the goal: from near demo 0's start to demo 1's goal
    reaching = SuffixPlanner(w, prefer_reaching=True).fit(demos)
    assert planner.plan([0.0, 0.1], [1.0, 0.9])["demo"] == 0  # the cost alone: stay close
    assert reaching.plan([0.0, 0.1], [1.0, 0.9])["demo"] == 1
    # a goal no demo reaches is reported, not hidden
    far = reaching.plan([0.0, 0.0], [5.0, 5.0])
    assert not far["reaches_goal"] and far["goal_gap"] > 4


pytest.importorskip("gymnasium_robotics")

from gpi.tasks.maze import SuffixFollower, generate_maze_demos, make_maze_env  # noqa: E402


@pytest.fixture(scope="module")
def umaze_demos():
    return generate_maze_demos("umaze", 400, seed=0, progress=False)


def test_the_waypoint_controller_reaches_its_goals(umaze_demos, tmp_path):
    d = umaze_demos
    assert len(d.states) == 400 and d.goals.shape == (400, 2)
    ends = np.array([s[-1, :2] for s in d.states])
    assert np.all(np.linalg.norm(ends - d.goals, axis=1) < 0.1)
    # legs chain: each starts where the previous one arrived
    np.testing.assert_allclose(d.states[1][0, :2], d.states[0][-1, :2], atol=0.1)
    d.save(tmp_path / "demos.npz")
    again = MazeDemos.load(tmp_path / "demos.npz")
    assert again.n_steps == d.n_steps and np.array_equal(again.goals, d.goals)


def test_planned_suffixes_are_followed_to_the_goal_closed_loop(umaze_demos):
    env = make_maze_env("umaze", continuing_task=False)
    planner = SuffixPlanner().fit(umaze_demos)
    grid = MazeGrid.from_env(env)
    cells = grid.free_cells
    rng = np.random.default_rng(5)
    wins = 0
    for ep in range(5):
        i, j = rng.choice(len(cells), 2, replace=False)
        obs, _ = env.reset(seed=ep, options={"reset_cell": cells[i], "goal_cell": cells[j]})
        goal = obs["desired_goal"]
        plan = planner.plan(obs["observation"], goal)
        follower = SuffixFollower().start(planner.suffix(plan, goal))
        for t in range(env.spec.max_episode_steps):
            if t == 40:  # a push off the path: the attraction brings it back
                env.unwrapped.point_env.data.qvel[:2] += rng.normal(0, 2.0, 2)
            obs, _, _, _, info = env.step(follower.act(obs["observation"]))
            if info["success"]:
                wins += 1
                break
    assert wins == 5


def test_generate_and_a_five_episode_eval_write_valid_files(tmp_path):
    import json

    from gpi.cli import main

    demos = tmp_path / "umaze.npz"
    argv = [
        "data",
        "generate",
        "maze",
        "--maze",
        "umaze",
        "--episodes",
        "600",
        "--seed",
        "1",
        "--out",
        str(demos),
        "--quiet",
    ]
    assert main(argv) == 0
    out = tmp_path / "results.json"
    argv = [
        "eval",
        "maze",
        "--maze",
        "umaze",
        "--seed",
        "0",
        "--episodes",
        "5",
        "--demos",
        str(demos),
        "--out",
        str(out),
        "--video",
        str(tmp_path),
        "--quiet",
    ]
    assert main(argv) == 0
    r = json.loads(out.read_text())
    assert r["n_episodes"] == 5 and len(r["per_episode"]) == 5
    assert 0 <= r["pc_success"] <= 100 and r["pc_success"] == 100.0
    assert {"p50", "p99"} <= set(r["plan_ms"]) and {"p50", "p99"} <= set(r["latency_us"])
    assert (tmp_path / "maze_umaze.png").exists()
    # the wrong maze's demos are refused by name
    argv[3] = "medium"
    assert main(argv) == 2


def test_start_at_the_goal_and_a_start_in_a_wall():
    demos = _hand_made()
    planner = SuffixPlanner().fit(demos)
    plan = planner.plan([1.0, 1.0], [1.0, 1.0])  # already there: the demo's last state
    assert plan["horizon"] == 1 and plan["reaches_goal"]
    assert len(planner.suffix(plan, [1.0, 1.0])) >= 1
    grid = MazeGrid(U_MAP)
    from gpi.tasks.maze import WaypointController

    with pytest.raises(ValueError, match="wall"):
        WaypointController(grid).set_goal(grid.cell_to_xy((2, 1)), grid.cell_to_xy((1, 1)))


def test_demos_write_a_minari_dataset(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    demos = generate_maze_demos("umaze", 3, seed=2, progress=False)
    demos.to_minari("pointmaze/umaze-gpi-test-v0")
    ds = minari.load_dataset("pointmaze/umaze-gpi-test-v0")
    assert ds.total_episodes == 3 and ds.total_steps == demos.n_steps - 3
    ep = next(ds.iterate_episodes())
    np.testing.assert_allclose(ep.observations["observation"], demos.states[0])
    assert ep.terminations[-1] and ep.rewards[-1] == 1.0
