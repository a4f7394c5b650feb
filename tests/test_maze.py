"""2D maze (PointMaze): the D4RL-style demonstrator, the suffix planner, the follower."""

import numpy as np
import pytest

from gpi.tasks.maze import (
    MazeGrid,
    SuffixPlanner,
    SuffixWeights,
    load_maze_demos,
    maze_demos,
    maze_demos_to_minari,
    save_maze_demos,
)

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
    return maze_demos("hand", [a, b], [np.zeros((11, 2))] * 2, goals)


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
                + 5 * np.linalg.norm(xg - demos.info["goals"][i])
                + 0.1 * (len(s) - 1 - k),
                i,
                k,
            )
            for i, s in enumerate(demos.observations)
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
    assert len(d.observations) == 400 and d.info["goals"].shape == (400, 2)
    ends = np.array([s[-1, :2] for s in d.observations])
    assert np.all(np.linalg.norm(ends - d.info["goals"], axis=1) < 0.1)
    # legs chain: each starts where the previous one arrived
    np.testing.assert_allclose(d.observations[1][0, :2], d.observations[0][-1, :2], atol=0.1)
    save_maze_demos(d, tmp_path / "demos.npz")
    again = load_maze_demos(tmp_path / "demos.npz")
    assert again.n_steps == d.n_steps and np.array_equal(again.info["goals"], d.info["goals"])
    assert again.info["maze"] == "umaze"


def _distance_to_polyline(p, P):
    a, b = P[:-1], P[1:]
    v = b - a
    s = np.clip(np.sum((p - a) * v, 1) / np.maximum(np.sum(v * v, 1), 1e-12), 0, 1)
    return float(np.min(np.linalg.norm(a + s[:, None] * v - p, axis=1)))


def test_planned_suffixes_end_at_the_goal_and_are_the_cheapest_by_brute_force(umaze_demos):
    env = make_maze_env("umaze", continuing_task=False)
    planner = SuffixPlanner().fit(umaze_demos)
    w = planner.weights
    cells = MazeGrid.from_env(env).free_cells
    rng = np.random.default_rng(5)
    for ep in range(5):
        i, j = rng.choice(len(cells), 2, replace=False)
        obs, _ = env.reset(seed=ep, options={"reset_cell": cells[i], "goal_cell": cells[j]})
        x0, goal = obs["observation"][:2], obs["desired_goal"]
        plan = planner.plan(x0, goal)
        np.testing.assert_allclose(planner.suffix(plan, goal)[-1], goal)
        # brute force over every (demo, step) whose demo ends within tolerance of the goal
        gaps = np.linalg.norm(umaze_demos.info["goals"] - goal, axis=1)
        ok = np.flatnonzero(gaps <= w.goal_tolerance)
        costs = []
        for d in ok:
            S = umaze_demos.observations[d][:, :2]
            remaining = len(S) - 1 - np.arange(len(S))
            D = w.start * np.linalg.norm(S - x0, axis=1) + w.goal * gaps[d] + w.length * remaining
            costs.append(float(D.min()))
        best = min(costs)
        assert plan["reaches_goal"] and plan["cost"] == pytest.approx(best)
    env.close()


def test_after_a_push_the_follower_returns_to_its_suffix(umaze_demos):
    """A kick across the path (t = 10) moves the agent off its suffix; within 25
    steps of the largest deviation the attraction halves it."""
    env = make_maze_env("umaze", continuing_task=False)
    planner = SuffixPlanner().fit(umaze_demos)
    cells = MazeGrid.from_env(env).free_cells
    rng = np.random.default_rng(5)
    pushed = 0
    for ep in range(8):
        i, j = rng.choice(len(cells), 2, replace=False)
        obs, _ = env.reset(seed=ep, options={"reset_cell": cells[i], "goal_cell": cells[j]})
        goal = obs["desired_goal"]
        path = planner.suffix(planner.plan(obs["observation"], goal), goal)
        if len(path) < 60:
            continue  # too short to push on the way
        follower = SuffixFollower().start(path)
        dist = []
        for t in range(80):
            if t == 10:  # across the path's local direction
                p = obs["observation"][:2]
                k = int(np.argmin(np.linalg.norm(path - p, axis=1)))
                v = path[min(k + 1, len(path) - 1)] - path[max(k - 1, 0)]
                env.unwrapped.point_env.data.qvel[:2] += (
                    1.5 * np.array([-v[1], v[0]]) / np.linalg.norm(v)
                )
            obs, _, _, _, info = env.step(follower.act(obs["observation"]))
            dist.append(_distance_to_polyline(obs["observation"][:2], path))
            if info["success"]:
                break
        peak = 10 + int(np.argmax(dist[10:35]))
        assert dist[peak] > 0.05  # the push moved it off
        assert min(dist[peak : peak + 25]) < 0.5 * dist[peak]  # and it came back
        pushed += 1
    assert pushed >= 3
    env.close()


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
    wins = sum(e["success"] for e in r["per_episode"])
    assert r["pc_success"] == pytest.approx(100.0 * wins / 5)
    assert all(e["steps"] < 300 for e in r["per_episode"] if e["success"])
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
    maze_demos_to_minari(demos, "pointmaze/umaze-gpi-test-v0")
    ds = minari.load_dataset("pointmaze/umaze-gpi-test-v0")
    assert ds.total_episodes == 3 and ds.total_steps == demos.n_steps - 3
    ep = next(ds.iterate_episodes())
    np.testing.assert_allclose(ep.observations["observation"], demos.observations[0])
    assert ep.terminations[-1] and ep.rewards[-1] == 1.0


def test_the_episode_seed_and_gpi_params_reach_the_follower():
    """MazeController starts a follower per episode: the episode's seed (the loop's
    `reset`) arrives at its runtime, and its λ are the GPIParams it was given (before:
    the follower was never seeded and re-declared its own λ)."""
    from gpi.control import GPIParams
    from gpi.tasks.maze.policy import MazeController

    params = GPIParams(k=1, lambda1=0.7, lambda2=0.3, projection="curve", backend="numpy")
    ctl = MazeController(SuffixPlanner(batch=1).fit(_hand_made()), "gpi", params)
    obs = np.r_[0.0, 0.1, 0.0, 0.0, 1.0, 0.9]
    for seed in (11, 12):
        ctl.reset(seed=[seed], env_ids=[0])
        ctl.begin(0, obs)
        rt = ctl.inner_.runtime
        assert rt.policy.lambda1 == 0.7 and rt.policy.lambda2 == 0.3
        fresh = np.random.default_rng(seed)
        assert rt._rng[0].bit_generator.state == fresh.bit_generator.state
