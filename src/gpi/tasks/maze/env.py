"""The PointMaze envs (gymnasium-robotics) and `MazeGrid`: the maze's cells (from the
env's `maze_map`), cell ↔ xy, and shortest paths over free cells (4-connected BFS).

Needs the `maze` extra (gymnasium-robotics, mujoco).
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["MAZES", "MazeGrid", "make_maze_env"]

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
