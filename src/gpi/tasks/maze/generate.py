"""Maze demonstrations: the waypoint controller drives the point mass between random goals
without resets (a new goal on arrival), as D4RL recorded maze2d; each leg from one
arrival to the next is a demonstration of states [x, y, vx, vy], env actions, and the
goal it reached. The default sets are generated once and cached."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gpi.data.gpi_npz import write_gpi_npz
from gpi.data.registry import load_demos
from gpi.data.types import DemoSet
from gpi.tasks.maze.env import MAZES, MazeGrid, make_maze_env
from gpi.tasks.maze.experts import WaypointController

__all__ = [
    "DEFAULT_LEGS",
    "load_maze_demos",
    "maze_demos",
    "maze_demos_to_minari",
    "maze_of",
    "save_maze_demos",
    "default_maze_demos",
    "default_maze_demos_path",
    "generate_maze_demos",
]


# a DemoSet of maze legs: states [x, y, vx, vy], actions, info {"task": "maze", "maze",
# "goals" (the goal each leg reached, one per leg)}
PER_EPISODE = ("goals",)


def maze_demos(maze: str, states, actions, goals) -> DemoSet:
    """Demonstration legs as a `DemoSet`: states (T_i, 4) [x, y, vx, vy], actions
    (T_i, 2), the goal (2,) each leg reached."""
    info = {"task": "maze", "maze": maze, "goals": np.asarray(goals, np.float64)}
    return DemoSet(observations=list(states), actions=list(actions), format="gpi-npz",
                   path=f"<{maze} demonstrations>", info=info)  # fmt: skip


def maze_of(demos: DemoSet) -> str:
    """The maze a DemoSet of legs is from, or a ValueError naming the file."""
    return demos.tagged("maze", "maze", *PER_EPISODE)


def save_maze_demos(demos: DemoSet, path) -> None:
    """One gpi-npz file (`load_maze_demos` reads it back)."""
    maze_of(demos)  # refuses other demonstrations
    write_gpi_npz(demos, path, per_episode=PER_EPISODE)


def load_maze_demos(path) -> DemoSet:
    """A file written by `save_maze_demos` (or the earlier layout, states under "states")."""
    demos = load_demos(path, format="gpi-npz")
    maze_of(demos)
    return demos


def maze_demos_to_minari(demos: DemoSet, dataset_id: str, success_radius: float = 0.45):
    """Write the legs as a Minari dataset (needs `minari`): Dict observations
    (observation, achieved_goal, desired_goal) as PointMaze's, sparse reward 1
    within `success_radius` of the leg's goal, each leg terminated on arrival."""
    try:
        import minari
        from minari.data_collector.episode_buffer import EpisodeBuffer
    except ImportError:
        raise ValueError("minari: not installed; pip install minari") from None
    env = make_maze_env(maze_of(demos), continuing_task=False)
    buffers = []
    for i, (S, A, g) in enumerate(zip(demos.observations, demos.actions, demos.info["goals"])):
        S = np.asarray(S, dtype=np.float64)
        goal = np.repeat(np.asarray(g, dtype=np.float64)[None], len(S), axis=0)
        reached = np.linalg.norm(S[1:, :2] - goal[1:], axis=1) <= success_radius
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations={
                    "observation": S,
                    "achieved_goal": S[:, :2].copy(),
                    "desired_goal": goal,
                },
                actions=np.asarray(A[:-1], dtype=np.float32),
                rewards=reached.astype(np.float64).tolist(),
                terminations=[False] * (len(S) - 2) + [True],
                truncations=[False] * (len(S) - 1),
            )
        )
    dataset = minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env,
        algorithm_name="gpi: D4RL-style waypoint controller (shortest cell path, PD)",
    )
    env.close()
    return dataset


def generate_maze_demos(
    maze: str,
    n_episodes: int | None = None,
    seed: int = 0,
    action_noise: float = 0.0,
    max_leg_steps: int = 1000,
    progress: bool = True,
    n_steps: int | None = None,
) -> DemoSet:
    """Legs between random free-cell goals, D4RL's way (see the module): `n_episodes`
    of them, or as many as make `n_steps` steps (D4RL's sets: 1M)."""
    if (n_episodes is None) == (n_steps is None):
        raise ValueError("give the number of episodes or of steps (one of them)")
    if n_episodes is not None and n_episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {n_episodes}")
    if n_steps is not None and n_steps < 2:
        raise ValueError(f"steps: expected >= 2, got {n_steps}")
    env = make_maze_env(maze, continuing_task=True, reset_target=False)
    grid = MazeGrid.from_env(env)
    rng = np.random.default_rng(seed)
    ctl = WaypointController(grid, rng=rng)
    cells = grid.free_cells
    obs, _ = env.reset(seed=seed)
    states, actions, goals = [], [], []
    bar = None
    if progress:
        from tqdm import tqdm

        total, unit = (n_episodes, "demo") if n_episodes else (n_steps, "step")
        bar = tqdm(total=total, desc=f"maze {maze}", unit=unit)
    done = 0
    while (n_episodes and len(states) < n_episodes) or (n_steps and done < n_steps):
        x = obs["observation"]
        goal_cell = cells[rng.integers(len(cells))]
        if np.array_equal(grid.xy_to_cell(x[:2]), goal_cell):
            continue
        goal = grid.cell_to_xy(goal_cell) + rng.uniform(-0.25, 0.25, 2) * grid.scaling
        ctl.set_goal(x[:2], goal)
        S, A = [], []
        for _ in range(max_leg_steps):
            a = ctl.act(x[:2], x[2:4])
            if action_noise > 0:
                a = np.clip(a + rng.normal(0.0, action_noise, 2), -1.0, 1.0)
            S.append(x.copy())
            A.append(a)
            obs, *_ = env.step(a)
            x = obs["observation"]
            if ctl.reached(x[:2]):
                break
        else:  # stuck (should not happen): drop the leg, start over from here
            continue
        S.append(x.copy())
        A.append(np.zeros(2))
        states.append(np.array(S))
        actions.append(np.array(A))
        goals.append(goal)
        done += len(S)
        if bar is not None:
            bar.update(1 if n_episodes else len(S))
    if bar is not None:
        bar.close()
    env.close()
    return maze_demos(maze, states, actions, np.array(goals))


def default_maze_demos_path(maze: str, paper_scale: bool = False, cache_dir=None):
    """Where the default demonstrations of `maze` are cached."""
    if maze not in MAZES:
        raise ValueError(f"maze: expected one of {sorted(MAZES)}, got {maze!r}")
    root = Path(cache_dir or os.environ.get("GPI_DATA_DIR") or Path.home() / ".cache" / "gpi")
    name = f"{maze}_1M" if paper_scale else f"{maze}_{DEFAULT_LEGS[maze]}"
    return root / "maze" / f"{name}_seed0.npz"


def default_maze_demos(maze: str, paper_scale: bool = False, cache_dir=None, progress=True):
    """The cached default demonstrations of `maze` (generated on first use): about a
    minute or two to build (umaze 3,000 legs, medium 1,500, large 3,000; seed 0), or 1M
    steps with `paper_scale` (D4RL's size)."""
    path = default_maze_demos_path(maze, paper_scale, cache_dir)
    if path.exists():
        return load_maze_demos(path)
    demos = (
        generate_maze_demos(maze, n_steps=1_000_000, progress=progress)
        if paper_scale
        else generate_maze_demos(maze, DEFAULT_LEGS[maze], progress=progress)
    )
    save_maze_demos(demos, path)
    return demos


DEFAULT_LEGS = {"umaze": 3000, "medium": 1500, "large": 3000}
