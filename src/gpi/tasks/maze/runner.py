"""The evaluation harness's runner for the mazes, and the figure of its episodes."""

from __future__ import annotations

import numpy as np

from gpi.tasks.maze.env import MazeGrid, make_maze_env
from gpi.tasks.maze.generate import MazeDemos
from gpi.tasks.maze.policy import ReplayController, SuffixFollower, SuffixPlanner

__all__ = ["MazeEpisodeRunner", "draw_maze"]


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
