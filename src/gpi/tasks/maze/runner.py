"""The evaluation harness's runner for the mazes, and the figure of its episodes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpi.eval.episodes import EpisodeRunnerBase, RunSpec, check_choice
from gpi.tasks.maze.env import MazeGrid, make_maze_env
from gpi.tasks.maze.generate import load_maze_demos, maze_of
from gpi.tasks.maze.policy import MazeController, SuffixPlanner

__all__ = ["MazeEpisodeEnv", "MazeEpisodeRunner", "MazeRun", "draw_maze"]


@dataclass(frozen=True)
class MazeRun(RunSpec):
    """A maze run: `maze`, `demos` (a demonstration file), `perturb`, `follow`
    ("gpi": closed loop, or "replay": the demo's recorded actions)."""

    maze: str | None = None
    demos: str | None = None
    perturb: bool = False
    follow: str = "gpi"

    def __post_init__(self):
        super().__post_init__()
        check_choice("follow", self.follow, ("gpi", "replay"))
        if not self.maze or not self.demos:
            raise ValueError(f"maze: a maze and a demo file are needed, got maze "
                             f"{self.maze!r}, demos {self.demos!r}")  # fmt: skip


class MazeEpisodeRunner(EpisodeRunnerBase):
    """The evaluation harness's runner for the mazes (`gpi.eval.harness.RUNNERS`).

    Built from a `MazeRun`. Start/goal
    pairs from each seed (two distinct free cells; the env adds its position
    noise), a plan per pair, followed closed loop (`follow="gpi"`) or by
    replaying the demo's recorded actions (`"replay"`, open loop): `MazeController`.
    Success is the env's `info["success"]` within its step limit. With `perturb`,
    the agent's velocity gets a random kick of 2 units/s a third of the way to the
    goal. A job with a video path returns its suffix and trace (artifacts `_path`,
    `_trace`, `_goal`) for `draw_maze`, and an mp4 of top views (`MazeEpisodeEnv.frame`:
    the demo being followed, κ on its suffix).
    """

    Spec = MazeRun

    def __init__(self, spec: dict | MazeRun):
        spec = MazeRun.of(spec)
        follow = spec.follow
        self.maze, self.perturb = spec.maze, spec.perturb
        self.demos = load_maze_demos(spec.demos)
        held = maze_of(self.demos)
        if held != self.maze:
            raise ValueError(f"--demos: {spec.demos} holds {held!r} demos, not {self.maze!r}")
        self.controller = MazeController(SuffixPlanner().fit(self.demos), follow)
        self.env = MazeEpisodeEnv(self.maze, self.perturb, self.controller)

    def describe(self) -> dict:
        return {
            "task": f"maze-{self.maze}",
            "policy": {
                **self.controller.to_dict(),
                "perturb": self.perturb,
                "n_demos": self.demos.n_episodes,
                "n_demo_states": self.demos.n_steps,
            },
            "n_demo_states": self.demos.n_steps,
            "policy_bytes": self.controller.nbytes,
            "max_steps": int(self.env.env.spec.max_episode_steps),
        }

    @staticmethod
    def summary(per_episode: list[dict]) -> dict:
        steps_ok = [e["steps"] for e in per_episode if e["success"]]
        return {"steps_to_goal_mean": float(np.mean(steps_ok)) if steps_ok else None}



class MazeEpisodeEnv:
    """One PointMaze env under the episode loop: each seed draws a start and a goal
    cell (distinct, free); the observation is [x, y, vx, vy, goal x, goal y]. With
    `perturb`, a kick at a third of the plan's horizon (read from the controller
    bound to it)."""

    n_envs = 1
    fps = 10

    def __init__(self, maze: str, perturb: bool, controller: MazeController):
        self.env = make_maze_env(maze, continuing_task=False)
        self.grid = MazeGrid.from_env(self.env)
        self.cells = self.grid.free_cells
        self.perturb, self.controller = perturb, controller
        self.video_prefix = f"maze_{maze}_"

    def reset(self, i: int, seed: int) -> bool:
        self.rng = np.random.default_rng(seed)
        self.start_goal = self.rng.choice(len(self.cells), 2, replace=False)
        a, b = self.start_goal
        self.obs, info = self.env.reset(
            seed=seed, options={"reset_cell": self.cells[a], "goal_cell": self.cells[b]}
        )
        self.trace, self.steps = [self.obs["observation"][:2].copy()], 0
        self.kick_at = None  # a third of the plan's horizon, read at the first step
        return bool(info["success"])

    def observations(self) -> np.ndarray:
        return np.r_[self.obs["observation"], self.obs["desired_goal"]]

    def step(self, action, active):
        if self.perturb and self.kick_at is None:
            self.kick_at = max(1, self.controller.episode_info(0)["plan_horizon"] // 3)
        if self.perturb and self.steps == self.kick_at:
            self.env.unwrapped.point_env.data.qvel[:2] += self.rng.normal(0.0, 2.0, 2)
        self.obs, _, _, _, info = self.env.step(action)
        self.trace.append(self.obs["observation"][:2].copy())
        self.steps += 1
        success = np.array([bool(info["success"])])
        return None, success, success

    def frame(self, i: int, controller, action) -> np.ndarray:
        """A top view: walls, the planned suffix (orange) and the path so far (blue),
        the agent, the goal (red) and κ, the suffix point nearest the agent (orange
        ring), labelled with the demo the suffix comes from and κ's step in it."""
        import cv2

        grid = self.grid
        rows, cols = grid.walls.shape
        cell = 48
        img = np.full((rows * cell, cols * cell, 3), 255, np.uint8)

        def px(xy):
            xy = np.asarray(xy, np.float64).reshape(-1, 2)
            u = (xy[:, 0] + grid.x_center) / grid.scaling * cell
            v = (grid.y_center - xy[:, 1]) / grid.scaling * cell
            return np.round(np.c_[u, v]).astype(np.int32)

        for r, c in np.argwhere(grid.walls):
            cv2.rectangle(img, (c * cell, r * cell), ((c + 1) * cell - 1, (r + 1) * cell - 1),
                          (90, 90, 90), -1)  # fmt: skip
        plan = controller.episode_info(i)  # the plan's demo, step and suffix (`_path`)
        path = plan.get("_path")
        agent = self.obs["observation"][:2]
        if path is not None:
            cv2.polylines(img, [px(path).reshape(-1, 1, 2)], False, (255, 150, 40), 2, cv2.LINE_AA)
            kappa = int(np.argmin(np.linalg.norm(path - agent, axis=1)))
            cv2.circle(img, tuple(px(path[kappa])[0]), 8, (255, 140, 0), 2, cv2.LINE_AA)
            label = f"demo {plan['plan_demo']} t={plan['plan_step'] + kappa}"
            cv2.putText(img, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 120, 0), 1)
        trace = np.array(self.trace)
        if len(trace) > 1:
            cv2.polylines(img, [px(trace).reshape(-1, 1, 2)], False, (40, 110, 220), 2, cv2.LINE_AA)
        cv2.drawMarker(img, tuple(px(self.obs["desired_goal"])[0]), (220, 40, 40),
                       cv2.MARKER_STAR, 16, 2)  # fmt: skip
        cv2.circle(img, tuple(px(agent)[0]), 6, (40, 110, 220), -1, cv2.LINE_AA)
        return img

    def record(self, i: int, stats, recorded: bool) -> dict:
        a, b = self.start_goal
        out = {
            "success": bool(stats.success),
            "steps": int(stats.steps),
            "start_cell": self.cells[a].tolist(),
            "goal_cell": self.cells[b].tolist(),
        }
        if recorded:  # the controller adds the plan's suffix (`_path`)
            out.update(_trace=np.array(self.trace), _goal=self.obs["desired_goal"])
        return out


def draw_maze(path, maze: str, artifacts: list[dict], per_episode: list[dict]) -> None:
    """The figure of the episodes that kept artifacts: the maze, each pair's chosen
    suffix (dashed) and executed path (solid)."""
    grid = MazeGrid.from_env(make_maze_env(maze, continuing_task=False))
    ok = {e["seed"]: e["success"] for e in per_episode}
    drawn = [(a["_path"], a["_trace"], a["_goal"], ok[a["seed"]]) for a in artifacts
             if "_trace" in a]  # fmt: skip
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
