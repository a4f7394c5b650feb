"""`gpi eval robomimic`: the task's own command line (registered in `gpi.registry`)."""

from __future__ import annotations

import argparse

from gpi.cli.common import (
    add_gpi_options,
    add_run_outputs,
    add_seed_arguments,
    at_least_one,
    executor_options,
    require,
)
from gpi.cli.paths import input_path
from gpi.cli.runs import (
    demo_task_spec,
    evaluate_and_write,
)
from gpi.eval.protocols import resolve_seeds
from gpi.tasks.robomimic.generate import default_demos_text
from gpi.tasks.robomimic.policy import ARM_PRESETS, ATTRACTION_FRAMES
from gpi.tasks.robomimic.protocols import ROBOMIMIC_PROTOCOLS

__all__ = ["add_eval_parser"]


def add_eval_parser(esub) -> None:
    """`gpi eval robomimic`"""
    r = esub.add_parser(
        "robomimic", help="robomimic Lift / Can / Square on robosuite 1.5 (Panda, OSC pose)"
    )
    r.add_argument("--task", required=True, choices=["lift", "can", "square"])
    r.add_argument(
        "--protocol",
        default=None,
        choices=["dp", "tune", "heldout"],
        help="dp 100000:+50, tune 300000:+100, heldout 200000:+200 (default dp; protocols.md)",
    )
    add_seed_arguments(r, "A:B, episode seeds A..B-1", "episodes (with --seed)")
    r.add_argument(
        "--demos",
        default=None,
        action=input_path("file"),
        help=f"robomimic HDF5 (generated or downloaded); default: the task's scripted demos "
        f"({default_demos_text()}), generated on first use under $GPI_DATA_DIR/robomimic",
    )
    r.add_argument("--n-demos", type=at_least_one, default=None, help="only the first N demos")
    r.add_argument(
        "--policy",
        default="gpi",
        choices=["gpi", "knn", "expert", "dp"],
        help="gpi; knn (k nearest states' actions: GPI's ablation); expert (the scripted "
        "expert, one fixed style, no noise); dp (--checkpoint from `gpi baseline train dp "
        "--robomimic`)",
    )
    r.add_argument(
        "--checkpoint", default=None, action=input_path(), help="dp: the checkpoint folder"
    )
    r.add_argument(
        "--sampler", default="ddim10", choices=["ddim10", "ddpm100"], help="dp: the sampler"
    )
    add_gpi_options(r)
    r.add_argument(
        "--rot-weight", dest="rot_weight", type=float, default=None,
        help="metres per radian of eef rotation in the metric",
    )  # fmt: skip
    r.add_argument(
        "--object-weight", dest="object_weight", type=float, default=None,
        help="weight of the object terms in the metric",
    )  # fmt: skip
    r.add_argument(
        "--frame", "--attraction-frame", dest="attraction_frame", default=None,
        choices=list(ATTRACTION_FRAMES),
        help="position pull toward κ's eef (world), or κ's position relative to the object "
        "while κ approaches it, the object itself once held (object; gpi.frames); "
        "object_pose: κ's eef pose relative to the object's pose (the rotation included), "
        "turned onto this object, and once held the object turned to κ's object's orientation",
    )  # fmt: skip
    r.add_argument(
        "--gripper", default=None, choices=["blend", "binary"],
        help="the composed gripper command (blend) or its sign (binary)",
    )  # fmt: skip
    r.add_argument(
        "--relative-quat", dest="relative_quat", default=None,
        choices=["chord", "geodesic", "off"],
        help="the object-to-eef quaternion in the metric: as a vector (chord), by the rotation "
        "geodesic (sign-blind), or left out",
    )  # fmt: skip
    add_run_outputs(r, "folder for an mp4 of the first episode")
    r.set_defaults(func=_cmd_eval_robomimic)


def _cmd_eval_robomimic(args: argparse.Namespace) -> int:
    require("eval robomimic", ("robosuite", "h5py", "mujoco"), "robomimic")

    run_on = executor_options(args, workers=1)  # one MuJoCo env per worker
    protocol, seeds, _, max_steps = resolve_seeds(
        ROBOMIMIC_PROTOCOLS, args.protocol, args.seeds, args.seed, args.episodes
    )
    spec = demo_task_spec(args, ARM_PRESETS)
    if args.policy == "dp":
        require("eval robomimic --policy dp", ("torch", "diffusers"), "baselines")
        if not args.checkpoint:
            raise ValueError("--policy dp: --checkpoint DIR (from `gpi baseline train dp`)")
        spec.update(checkpoint=args.checkpoint, sampler=args.sampler)
    return evaluate_and_write("robomimic", spec, seeds, args, run_on, n_videos=1,
                               max_steps=max_steps, protocol=protocol)  # fmt: skip
