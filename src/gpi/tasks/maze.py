"""2D maze task adapter (D4RL maze2d style) on gymnasium-robotics PointMaze.

* `MazeGrid`: the maze's cells (from the env's `maze_map`), cell ↔ xy, and
  shortest paths over free cells (4-connected BFS).
* `WaypointController`: D4RL's demonstrator: the shortest cell path to the
  goal, its waypoints (cell centres) jittered, tracked by a PD law
  a = clip(p·(w − x) + d·v, −1, 1) with p = 10, d = −1; the next waypoint
  when within 0.1 of the current one.
* `generate_maze_demos`: the controller drives the point mass between random
  goals without resets (a new goal on arrival), as D4RL recorded maze2d;
  each leg from one arrival to the next is a demonstration of states
  [x, y, vx, vy], env actions, and the goal it reached.

Needs the `maze` extra (gymnasium-robotics, mujoco).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAZES",
    "MazeGrid",
    "MazeDemos",
    "WaypointController",
    "generate_maze_demos",
    "make_maze_env",
    "MazeEpisodeRunner",
    "ReplayController",
    "SuffixFollower",
    "draw_maze",
    "default_maze_demos",
    "default_maze_demos_path",
]

MAZES = {
    "umaze": "PointMaze_UMaze-v3",
    "medium": "PointMaze_Medium-v3",
    "large": "PointMaze_Large-v3",
}


def make_maze_env(maze: str, **kwargs):
    """The real PointMaze env for `maze` in MAZES (MuJoCo; headless)."""
    if maze not in MAZES:
        raise ValueError(f"maze: expected one of {sorted(MAZES)}, got {maze!r}")
    import warnings

    import gymnasium as gym

    with warnings.catch_warnings():  # its import warns about Adroit reward versions
        warnings.simplefilter("ignore")
        import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(MAZES[maze], **kwargs)


class MazeGrid:
    """Free cells of a maze map (0 free, 1 wall; other markers count as free)."""

    def __init__(self, maze_map, scaling: float = 1.0):
        m = np.asarray([[1 if c == 1 else 0 for c in row] for row in maze_map], dtype=np.int8)
        if m.ndim != 2 or m.size == 0:
            raise ValueError("maze_map: expected a non-empty 2-D grid")
        self.walls = m.astype(bool)
        self.scaling = float(scaling)
        rows, cols = m.shape
        # PointMaze's frame: the map centred on the origin, rows going down in y
        self.x_center = cols / 2 * self.scaling
        self.y_center = rows / 2 * self.scaling

    @classmethod
    def from_env(cls, env) -> MazeGrid:
        maze = env.unwrapped.maze
        return cls(maze.maze_map, maze.maze_size_scaling)

    @property
    def free_cells(self) -> np.ndarray:
        """(n, 2) [row, col] of the free cells, row-major."""
        return np.argwhere(~self.walls)

    def cell_to_xy(self, rc) -> np.ndarray:
        rc = np.asarray(rc, dtype=np.float64)
        x = (rc[..., 1] + 0.5) * self.scaling - self.x_center
        y = self.y_center - (rc[..., 0] + 0.5) * self.scaling
        return np.stack([x, y], axis=-1)

    def xy_to_cell(self, xy) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        col = np.floor((xy[..., 0] + self.x_center) / self.scaling)
        row = np.floor((self.y_center - xy[..., 1]) / self.scaling)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def is_free(self, rc) -> bool:
        r, c = (int(v) for v in rc)
        rows, cols = self.walls.shape
        return 0 <= r < rows and 0 <= c < cols and not self.walls[r, c]

    def shortest_path(self, start, goal) -> list[tuple[int, int]] | None:
        """Cells from `start` to `goal` inclusive (BFS, 4-connected); None if unreachable."""
        start, goal = tuple(int(v) for v in start), tuple(int(v) for v in goal)
        for name, cell in (("start", start), ("goal", goal)):
            if not self.is_free(cell):
                raise ValueError(f"{name} cell {cell} is a wall or outside the maze")
        prev = {start: None}
        queue = deque([start])
        while queue:
            cur = queue.popleft()
            if cur == goal:
                break
            r, c = cur
            for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if nxt not in prev and self.is_free(nxt):
                    prev[nxt] = cur
                    queue.append(nxt)
        if goal not in prev:
            return None
        path, cur = [], goal
        while cur is not None:
            path.append(cur)
            cur = prev[cur]
        return path[::-1]


class WaypointController:
    """D4RL's maze2d demonstrator: waypoints along the shortest cell path, PD tracking."""

    def __init__(
        self,
        grid: MazeGrid,
        p_gain: float = 10.0,
        d_gain: float = -1.0,
        tolerance: float = 0.1,
        jitter: float = 0.2,
        rng=None,
    ):
        self.grid = grid
        self.p_gain, self.d_gain = float(p_gain), float(d_gain)
        self.tolerance, self.jitter = float(tolerance), float(jitter)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.waypoints = np.zeros((0, 2))
        self.index = 0

    def set_goal(self, position, goal) -> None:
        """Plan the waypoints from `position` to the point `goal`."""
        path = self.grid.shortest_path(self.grid.xy_to_cell(position), self.grid.xy_to_cell(goal))
        if path is None:
            raise ValueError(
                f"goal {np.round(goal, 3)} cannot be reached from {np.round(position, 3)}"
            )
        centres = self.grid.cell_to_xy(np.array(path[1:-1], dtype=np.float64).reshape(-1, 2))
        # D4RL jitters each waypoint by −U(0, 1)·0.2 per coordinate
        centres = centres - self.rng.uniform(0, 1, centres.shape) * self.jitter
        self.waypoints = np.vstack([centres, np.asarray(goal, dtype=np.float64)[None]])
        self.index = 0

    def act(self, position, velocity) -> np.ndarray:
        position = np.asarray(position, dtype=np.float64)
        while (
            self.index < len(self.waypoints) - 1
            and np.linalg.norm(self.waypoints[self.index] - position) < self.tolerance
        ):
            self.index += 1
        target = self.waypoints[self.index]
        a = self.p_gain * (target - position) + self.d_gain * np.asarray(velocity, dtype=np.float64)
        return np.clip(a, -1.0, 1.0)

    def reached(self, position) -> bool:
        return bool(np.linalg.norm(self.waypoints[-1] - np.asarray(position)) < self.tolerance)


@dataclass
class MazeDemos:
    """Demonstration legs: states (T_i, 4) [x, y, vx, vy], actions (T_i, 2), goals (n, 2)."""

    maze: str
    states: list[np.ndarray]
    actions: list[np.ndarray]
    goals: np.ndarray

    @property
    def n_steps(self) -> int:
        return int(sum(len(s) for s in self.states))

    def save(self, path) -> None:
        from gpi.io import write_npz

        lengths = np.array([len(s) for s in self.states], dtype=np.int64)
        write_npz(
            path,
            {
                "states": np.concatenate(self.states),
                "actions": np.concatenate(self.actions),
                "episode_ends": np.cumsum(lengths),
                "goals": self.goals,
            },
            {"task": "maze", "maze": self.maze},
        )

    def to_minari(self, dataset_id: str, success_radius: float = 0.45):
        """Write the legs as a Minari dataset (needs `minari`): Dict observations
        (observation, achieved_goal, desired_goal) as PointMaze's, sparse reward 1
        within `success_radius` of the leg's goal, each leg terminated on arrival."""
        try:
            import minari
            from minari.data_collector.episode_buffer import EpisodeBuffer
        except ImportError:
            raise ValueError("minari: not installed; pip install minari") from None
        env = make_maze_env(self.maze, continuing_task=False)
        buffers = []
        for i, (S, A, g) in enumerate(zip(self.states, self.actions, self.goals)):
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

    @classmethod
    def load(cls, path) -> MazeDemos:
        from gpi.data import load_demos

        d = load_demos(path, format="gpi-npz")
        if d.info.get("task") != "maze" or "goals" not in d.info:
            raise ValueError(f"{path}: not a maze demonstration file")
        return cls(d.info["maze"], d.observations, d.actions, d.info["goals"])


def generate_maze_demos(
    maze: str,
    n_episodes: int | None = None,
    seed: int = 0,
    action_noise: float = 0.0,
    max_leg_steps: int = 1000,
    progress: bool = True,
    n_steps: int | None = None,
) -> MazeDemos:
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
    return MazeDemos(maze, states, actions, np.array(goals))


@dataclass(frozen=True)
class SuffixWeights:
    """The paper's selection cost
    D(i, k) = start·‖x0 − x_k‖ + goal·‖x_g − g_i‖ + length·(H_i − k)."""

    start: float = 10.0
    goal: float = 5.0
    # the paper's 0.1 per step made the last state of a demo ending at the start
    # (a zero-length suffix) cheaper than any real path here: PointMaze legs run
    # 80–250 steps of 0.01 s, so 0.1·(H − k) outweighed a goal term of a whole cell
    length: float = 0.01
    # a plan whose demo ends farther than this from the task goal is reported
    # as not reaching it (no demo suffix does)
    goal_tolerance: float = 0.5


class SuffixPlanner:
    """Choose (demo i, step k) minimising D(i, k) over every demo state, exactly.

    When some demos end within `goal_tolerance` of the task's goal, only they
    are candidates (`prefer_reaching`). Demos are indexed by goal and by the
    box around their positions: the goal
    term plus start·(distance from x0 to the box) bounds D from below for all
    of a demo's steps, so demos are visited in order of that bound, in
    batches, and the search stops when the next batch's bound exceeds the
    best D so far; each batch is one vectorised pass over its demos' states.
    """

    def __init__(
        self, weights: SuffixWeights | None = None, batch: int = 32, prefer_reaching: bool = True
    ):
        self.weights = weights or SuffixWeights()
        self.batch = int(batch)
        # minimise D over the demos whose goal is within goal_tolerance of the task's
        # when there are any (False: over all demos, the paper's selection as written)
        self.prefer_reaching = bool(prefer_reaching)

    def fit(self, demos: MazeDemos) -> SuffixPlanner:
        if not demos.states:
            raise ValueError("demos: no demonstrations to plan from")
        self.demos_ = demos
        self.positions_ = np.concatenate([s[:, :2] for s in demos.states])
        lengths = np.array([len(s) for s in demos.states], dtype=np.int64)
        self.ends_ = np.cumsum(lengths)
        self.starts_ = self.ends_ - lengths
        self.step_ = np.concatenate([np.arange(n) for n in lengths])
        self.remaining_ = np.concatenate([n - 1 - np.arange(n) for n in lengths])  # H_i − k
        self.goals_ = np.asarray(demos.goals, dtype=np.float64)
        self.box_lo_ = np.array([s[:, :2].min(axis=0) for s in demos.states])
        self.box_hi_ = np.array([s[:, :2].max(axis=0) for s in demos.states])
        return self

    def plan(self, start, goal) -> dict:
        """{demo, step, cost, horizon (steps of the suffix), visited demos}."""
        x0 = np.asarray(start, dtype=np.float64)[:2]
        xg = np.asarray(goal, dtype=np.float64)[:2]
        w = self.weights
        goal_dist = np.linalg.norm(self.goals_ - xg, axis=1)
        goal_term = w.goal * goal_dist
        # demos that end at the goal first: the paper's cost alone can prefer a
        # demo that ends near the start (a short suffix), then a line through walls
        cand = np.flatnonzero(goal_dist <= w.goal_tolerance) if self.prefer_reaching else None
        if cand is None or cand.size == 0:
            cand = np.arange(goal_dist.size)
        gap = np.maximum(np.maximum(self.box_lo_[cand] - x0, x0 - self.box_hi_[cand]), 0.0)
        bound = np.full(goal_dist.size, np.inf)
        bound[cand] = goal_term[cand] + w.start * np.linalg.norm(gap, axis=1)
        order = cand[np.argsort(bound[cand], kind="stable")]
        best = (np.inf, -1, -1)
        visited = 0
        for s in range(0, order.size, self.batch):
            ids = order[s : s + self.batch]
            if bound[ids[0]] >= best[0]:
                break
            lengths = self.ends_[ids] - self.starts_[ids]
            # the batch's state indices, without a Python loop: each demo's start,
            # repeated over its length, plus the position within it
            first = np.cumsum(lengths) - lengths
            idx = np.repeat(self.starts_[ids] - first, lengths) + np.arange(lengths.sum())
            owner = np.repeat(ids, lengths)
            D = (
                w.start * np.linalg.norm(self.positions_[idx] - x0, axis=1)
                + goal_term[owner]
                + w.length * self.remaining_[idx]
            )
            j = int(np.argmin(D))
            if D[j] < best[0]:
                best = (float(D[j]), int(owner[j]), int(self.step_[idx[j]]))
            visited += ids.size
        cost, demo, step = best
        horizon = len(self.demos_.states[demo]) - step
        miss = float(np.linalg.norm(self.goals_[demo] - xg))
        return {
            "demo": demo,
            "step": step,
            "cost": cost,
            "horizon": horizon,
            "visited": visited,
            "goal_gap": miss,
            "reaches_goal": miss <= w.goal_tolerance,
        }

    def suffix(self, plan: dict, goal) -> np.ndarray:
        """The plan's positions (T, 2): the demo from its step to its end, then a
        straight last segment to the task's goal (the demo ends at its own goal)."""
        s = self.demos_.states[plan["demo"]][plan["step"] :, :2]
        gap = np.asarray(goal, dtype=np.float64)[:2] - s[-1]
        n = max(1, int(np.ceil(np.linalg.norm(gap) / 0.05)))  # steps of ~ one demo step
        tail = s[-1] + gap * (np.arange(1, n + 1) / n)[:, None]
        return np.vstack([s, tail])


class SuffixFollower:
    """Follow a planned suffix closed loop with GPI's flow, then PD to forces.

    The plan (positions (T, 2)) is one demonstration curve for `GPIPolicy`
    (K = 1, exact curve projection): at a position x the flow gives the
    displacement u = λ1·(tangent at the nearest point κ) + λ2·(x_κ − x) per step;
    a push off the path is pulled back by the attraction term. The point mass
    takes forces, so the adapter tracks the flow with a PD law on a look-ahead
    target, a = clip(kp·lookahead·u + kd·(u/dt − v), −1, 1).
    """

    def __init__(
        self,
        lambda1: float = 1.0,
        lambda2: float = 0.5,
        kp: float = 12.5,
        kd: float = 1.2,
        lookahead: float = 5.0,
        dt: float = 0.01,
    ):
        self.lambda1, self.lambda2 = float(lambda1), float(lambda2)
        self.kp, self.kd, self.lookahead, self.dt = (
            float(kp),
            float(kd),
            float(lookahead),
            float(dt),
        )

    def start(self, plan_positions: np.ndarray) -> SuffixFollower:
        from gpi.policy import GPIPolicy

        P = np.asarray(plan_positions, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2:
            raise ValueError(f"plan: expected (T >= 2, 2) positions, got {P.shape}")
        self.policy_ = GPIPolicy(
            k=1, lambda1=self.lambda1, lambda2=self.lambda2, projection="curve", backend="numpy"
        ).fit([P])
        return self

    def reset(self, seed=None, env_ids=None) -> None:
        """A follower holds no state beyond its plan (`start`)."""

    def act(self, observation: np.ndarray) -> np.ndarray:
        """Forces for one observation (4,) [x, y, vx, vy] or a batch (B, 4)."""
        x = np.asarray(observation, dtype=np.float64)
        u = self.policy_.act(x[:2]) if x.ndim == 1 else self.policy_.act_batch(x[:, :2])
        a = self.kp * self.lookahead * u + self.kd * (u / self.dt - x[..., 2:4])
        return np.clip(a, -1.0, 1.0)


class ReplayController:
    """Open loop: a demo's recorded actions from the planned step on, then zeros."""

    def start(self, actions: np.ndarray) -> ReplayController:
        self.actions_ = np.asarray(actions, dtype=np.float64)
        self.reset()
        return self

    def reset(self, seed=None, env_ids=None) -> None:
        self.t_ = 0

    def act(self, observation: np.ndarray) -> np.ndarray:
        a = self.actions_[self.t_] if self.t_ < len(self.actions_) else np.zeros(2)
        self.t_ += 1
        return a


def default_maze_demos_path(maze: str, paper_scale: bool = False, cache_dir=None):
    """Where the default demonstrations of `maze` are cached."""
    import os
    from pathlib import Path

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
        return MazeDemos.load(path)
    demos = (
        generate_maze_demos(maze, n_steps=1_000_000, progress=progress)
        if paper_scale
        else generate_maze_demos(maze, DEFAULT_LEGS[maze], progress=progress)
    )
    demos.save(path)
    return demos


DEFAULT_LEGS = {"umaze": 3000, "medium": 1500, "large": 3000}


class MazeEpisodeRunner:
    """The evaluation harness's runner for the mazes (`gpi.eval.harness.RUNNERS`).

    spec: {"maze", "demos": a demonstration file, "perturb", "follow"}. Start/goal
    pairs from each seed (two distinct free cells; the env adds its position
    noise), a plan per pair, followed closed loop (`follow="gpi"`) or by
    replaying the demo's recorded actions (`"replay"`, open loop). Success is the
    env's `info["success"]` within its step limit. With `perturb`, the agent's
    velocity gets a random kick of 2 units/s a third of the way to the goal. A job
    with a video path returns its suffix and trace (artifacts `_path`, `_trace`,
    `_goal`) for `draw_maze`.
    """

    def __init__(self, spec: dict):
        follow = spec.get("follow", "gpi")
        if follow not in ("gpi", "replay"):
            raise ValueError(f"follow: expected 'gpi' or 'replay', got {follow!r}")
        self.maze, self.follow, self.perturb = spec["maze"], follow, bool(spec.get("perturb"))
        self.demos = MazeDemos.load(spec["demos"])
        if self.demos.maze != self.maze:
            raise ValueError(
                f"--demos: {spec['demos']} holds {self.demos.maze!r} demos, not {self.maze!r}"
            )
        self.env = make_maze_env(self.maze, continuing_task=False)
        self.cells = MazeGrid.from_env(self.env).free_cells
        self.planner = SuffixPlanner().fit(self.demos)

    def describe(self) -> dict:
        return {
            "task": f"maze-{self.maze}",
            "policy": {
                "name": "gpi" if self.follow == "gpi" else "replay",
                "follow": self.follow,
                "perturb": self.perturb,
                "n_demos": len(self.demos.states),
                "n_demo_states": self.demos.n_steps,
            },
            "n_demo_states": self.demos.n_steps,
            "policy_bytes": int(
                sum(s.nbytes + a.nbytes for s, a in zip(self.demos.states, self.demos.actions))
            ),  # fmt: skip
            "max_steps": int(self.env.spec.max_episode_steps),
        }

    @staticmethod
    def summary(per_episode: list[dict]) -> dict:
        steps_ok = [e["steps"] for e in per_episode if e["success"]]
        return {"steps_to_goal_mean": float(np.mean(steps_ok)) if steps_ok else None}

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        import time

        env, planner, cells = self.env, self.planner, self.cells
        episodes, plan_ms, step_us = [], [], []
        for seed, _policy_seed, video in jobs:
            rng = np.random.default_rng(seed)
            i, j = rng.choice(len(cells), 2, replace=False)
            obs, info = env.reset(
                seed=seed, options={"reset_cell": cells[i], "goal_cell": cells[j]}
            )
            x0, goal = obs["observation"], obs["desired_goal"]
            t = time.perf_counter()
            plan = planner.plan(x0, goal)
            plan_ms.append((time.perf_counter() - t) * 1e3)
            path = planner.suffix(plan, goal)
            if self.follow == "gpi":
                controller = SuffixFollower().start(path)
            else:
                controller = ReplayController().start(
                    self.demos.actions[plan["demo"]][plan["step"] :]
                )
            kick_at = max(1, plan["horizon"] // 3) if self.perturb else -1
            trace, success, steps = [x0[:2].copy()], bool(info["success"]), 0
            while not success and steps < max_steps:
                if steps == kick_at:
                    env.unwrapped.point_env.data.qvel[:2] += rng.normal(0.0, 2.0, 2)
                t = time.perf_counter()
                action = controller.act(obs["observation"])
                step_us.append((time.perf_counter() - t) * 1e6)
                obs, _, _, _, info = env.step(action)
                trace.append(obs["observation"][:2].copy())
                success = bool(info["success"])
                steps += 1
            episode = {
                "success": success,
                "steps": steps,
                "start_cell": cells[i].tolist(),
                "goal_cell": cells[j].tolist(),
                "plan_demo": plan["demo"],
                "plan_step": plan["step"],
                "plan_horizon": plan["horizon"],
                "plan_reaches_goal": plan["reaches_goal"],
            }
            if video is not None:
                episode.update(_path=path, _trace=np.array(trace), _goal=goal)
            episodes.append(episode)
        return {"episodes": episodes, "call_us": step_us, "plan_ms": plan_ms}


def draw_maze(path, maze: str, artifacts: list[dict], per_episode: list[dict]) -> None:
    """The figure of the episodes that kept artifacts: the maze, each pair's chosen
    suffix (dashed) and executed path (solid)."""
    grid = MazeGrid.from_env(make_maze_env(maze, continuing_task=False))
    ok = {e["seed"]: e["success"] for e in per_episode}
    drawn = [(a["_path"], a["_trace"], a["_goal"], ok[a["seed"]]) for a in artifacts]
    _draw(path, grid, drawn, maze)


def _draw(path, grid: MazeGrid, drawn, maze: str) -> None:
    """The maze, each pair's chosen suffix (dashed) and executed path (solid)."""
    import matplotlib

    matplotlib.use("Agg")
    from pathlib import Path

    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(drawn), figsize=(3.2 * len(drawn), 3.2), squeeze=False)
    for ax, (plan, trace, goal, ok) in zip(axes[0], drawn):
        for r, c in np.argwhere(grid.walls):
            x, y = grid.cell_to_xy((r, c))
            h = grid.scaling / 2
            ax.add_patch(plt.Rectangle((x - h, y - h), 2 * h, 2 * h, color="0.35"))
        ax.plot(plan[:, 0], plan[:, 1], "--", color="tab:orange", label="chosen suffix")
        ax.plot(trace[:, 0], trace[:, 1], "-", color="tab:blue", label="executed")
        ax.plot(*trace[0], "o", color="tab:green")
        ax.plot(*goal, "*", color="tab:red", ms=12)
        ax.set_title(f"{maze}: {'success' if ok else 'fail'}", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(out)
