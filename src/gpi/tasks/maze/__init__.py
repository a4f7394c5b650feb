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

Parts, as in `gpi.tasks.robomimic` and `gpi.tasks.aloha`: the env and its grid (`env`),
the waypoint demonstrator (`experts`), the demonstration legs (`generate`), the suffix
planner and followers (`policy`), and the evaluation runner and its figure (`runner`).
"""

from gpi.tasks.maze.env import MAZES, MazeGrid, make_maze_env
from gpi.tasks.maze.experts import WaypointController
from gpi.tasks.maze.generate import DEFAULT_LEGS as DEFAULT_LEGS
from gpi.tasks.maze.generate import (
    default_maze_demos,
    default_maze_demos_path,
    generate_maze_demos,
    load_maze_demos,
    maze_demos,
    maze_demos_to_minari,
    save_maze_demos,
)
from gpi.tasks.maze.policy import ReplayController, SuffixFollower
from gpi.tasks.maze.policy import SuffixPlanner as SuffixPlanner
from gpi.tasks.maze.policy import SuffixWeights as SuffixWeights
from gpi.tasks.maze.runner import MazeEpisodeRunner, draw_maze

__all__ = [
    "MAZES",
    "MazeGrid",
    "load_maze_demos",
    "maze_demos",
    "maze_demos_to_minari",
    "save_maze_demos",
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
