"""`gpi eval adroit`: the task's own command line (registered in `gpi.registry`)."""

from __future__ import annotations

import argparse

from gpi.cli.common import (
    add_gpi_options,
    add_run_outputs,
    add_seed_arguments,
    executor_options,
    require,
    seed_options,
)
from gpi.cli.paths import input_path
from gpi.cli.runs import (
    demo_task_spec,
    evaluate_and_write,
)
from gpi.tasks.adroit import ADROIT_PRESETS

__all__ = ["add_eval_parser"]

# Adroit evaluation seeds start far above any generation seed (generation uses
# 0, 1, … by default: 5,000 episodes take about 6,000 seeds).
ADROIT_EVAL_SEED = 1_000_000


def add_eval_parser(esub) -> None:
    """`gpi eval adroit`"""
    a = esub.add_parser(
        "adroit", help="Adroit hand (Door, Pen, Hammer, Relocate) from expert demos"
    )
    a.add_argument("--task", required=True, choices=["door", "hammer", "pen", "relocate"])
    add_seed_arguments(
        a, f"A:B, env seeds A..B-1 (default {ADROIT_EVAL_SEED}:+100)", "episodes (default 100)"
    )
    a.add_argument(
        "--demos",
        action=input_path(),
        default=None,
        help="demonstrations (gpi data generate adroit, or door_human_demos.npz); "
        "default: cached expert episodes, generated on first use",
    )
    a.add_argument(
        "--n-demos",
        type=int,
        default=None,
        help="expert episodes (default 1000; the paper: 5000); with --demos, the first N",
    )
    a.add_argument(
        "--policy", default="gpi", choices=["gpi", "expert"], help="expert: the DAPG mean"
    )
    add_gpi_options(a)
    a.add_argument(
        "--object-weight",
        dest="object_weight",
        type=float,
        default=None,
        help="weight of the non-joint coordinates in the metric",
    )
    add_run_outputs(a, "folder for mp4s of the first two episodes")
    a.set_defaults(func=_cmd_eval_adroit)


def _cmd_eval_adroit(args: argparse.Namespace) -> int:
    require("eval adroit", ("gymnasium_robotics", "mujoco"), "adroit")
    run_on = executor_options(args, workers=1)  # one MuJoCo env: cheap beside the build
    seeds = seed_options(args, first=ADROIT_EVAL_SEED, episodes=100)
    spec = demo_task_spec(args, ADROIT_PRESETS)
    return evaluate_and_write("adroit", spec, seeds, args, run_on, max_steps=200, n_videos=2)
