"""`gpi eval maze`: the task's own command line (registered in `gpi.registry`)."""

from __future__ import annotations

import argparse

from gpi.cli.common import (
    add_run_outputs,
    add_seed_arguments,
    executor_options,
    require,
    seed_options,
)
from gpi.cli.paths import input_path
from gpi.cli.runs import (
    evaluate_or_record,
    record_after,
)
from gpi.eval.harness import format_summary
from gpi.io import write_json
from gpi.tasks.maze import default_maze_demos, default_maze_demos_path, draw_maze

__all__ = ["add_eval_parser"]


def add_eval_parser(esub) -> None:
    """`gpi eval maze`"""
    m = esub.add_parser("maze", help="2D PointMaze: plan a demo suffix, follow it with GPI")
    m.add_argument("--maze", required=True, choices=["umaze", "medium", "large"])
    add_seed_arguments(m, "A:B, pair seeds A..B-1", "pairs (default 100)")
    m.add_argument(
        "--demos",
        default=None,
        action=input_path(),
        help="from `gpi data generate maze` (default: cached)",
    )
    m.add_argument("--paper-scale", action="store_true", help="default demos of 1M steps")
    m.add_argument("--perturb", action="store_true", help="kick the agent a third of the way")
    m.add_argument(
        "--follow", default="gpi", choices=["gpi", "replay"], help="closed loop or open-loop replay"
    )
    add_run_outputs(m, "folder for the figure and mp4s of the first four pairs")
    m.set_defaults(func=_cmd_eval_maze)


def _cmd_eval_maze(args: argparse.Namespace) -> int:
    require("eval maze", ("gymnasium_robotics", "mujoco"), "maze")
    run_on = executor_options(args, workers=1)
    seeds = seed_options(args, first=0, episodes=100)
    demos = args.demos
    if demos is None:  # generated once and cached, then read by the runner
        path = default_maze_demos_path(args.maze, args.paper_scale)
        if not path.exists():
            default_maze_demos(args.maze, paper_scale=args.paper_scale, progress=not args.quiet)
        demos = str(path)
    spec = {"maze": args.maze, "demos": demos, "perturb": args.perturb, "follow": args.follow}
    artifacts: list = []
    r = evaluate_or_record(
        "maze",
        spec,
        seeds,
        args,
        max_steps=None,  # the env's own step limit
        video_dir=args.video,
        n_videos=4,
        progress=not args.quiet,
        artifacts=artifacts,
        **run_on,
    )
    if r is None:
        return 0
    print(format_summary(r))
    figure = None
    if args.video is not None:
        figure = f"{args.video}/maze_{args.maze}.png"
        draw_maze(figure, args.maze, artifacts, r["per_episode"])
    if args.out:
        write_json(args.out, r)
    for path in (args.out, figure):
        if path:
            print(path)
    record_after("maze", spec, r, args)
    return 0
