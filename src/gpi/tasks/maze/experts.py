"""D4RL's maze2d demonstrator: the shortest cell path to the goal, its waypoints (cell
centres) jittered, tracked by a PD law a = clip(p·(w − x) + d·v, −1, 1) with p = 10,
d = −1; the next waypoint when within 0.1 of the current one."""

from __future__ import annotations

import numpy as np

from gpi.tasks.maze.env import MazeGrid

__all__ = ["WaypointController"]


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
