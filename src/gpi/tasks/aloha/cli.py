"""`gpi eval aloha`: the task's own command line (registered in `gpi.registry`)."""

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
from gpi.tasks.aloha.policy import ALOHA_FRAMES, ALOHA_PRESETS
from gpi.tasks.aloha.protocols import ALOHA_PROTOCOLS

__all__ = ["add_eval_parser"]


def add_eval_parser(esub) -> None:
    """`gpi eval aloha`"""
    r = esub.add_parser(
        "aloha", help="bimanual ALOHA sim (gym-aloha): transfer-cube, insertion; 14 joints"
    )
    r.add_argument("--task", required=True, choices=["transfer-cube", "insertion"])
    r.add_argument("--obs", default="state", choices=["state", "pixels"],
                   help="state: [qpos, object poses] (privileged); pixels: qpos and the "
                   "top camera through the action CNN (--encoder)")  # fmt: skip
    r.add_argument(
        "--protocol", default="heldout", choices=["tune", "heldout"],
        help="tune 300000:+50, heldout 200000:+50 (default heldout; protocols.md)",
    )  # fmt: skip
    add_seed_arguments(r, "A:B, episode seeds A..B-1", "episodes (with --seed)")
    r.add_argument("--demos", default=None, action=input_path(),
                   help="state and pixels/segment: ALOHA episode folder (`gpi data generate "
                   "aloha`)")  # fmt: skip
    r.add_argument("--encoder", default=None, choices=["segment", "action"],
                   help="pixels: segment (the objects' poses from the top camera by colour, "
                   "no learned model, then the state policy; default) or action (the "
                   "paper's action CNN, --checkpoint)")  # fmt: skip
    r.add_argument("--checkpoint", default=None, action=input_path(aliases=("shipped",)),
                   help="pixels/action: action-CNN checkpoint with its demo database "
                   "(default: the shipped one, `gpi train encoder aloha`)")  # fmt: skip
    r.add_argument("--n-demos", type=at_least_one, default=None, help="only the first N demos")
    r.add_argument("--policy", default="gpi", choices=["gpi"])
    add_gpi_options(r)
    r.add_argument("--frame", dest="frame", default=None, choices=list(ALOHA_FRAMES),
                   help="state: object (the grippers' motion in the approached object's "
                   "frame, through IK; default), world (the same in world coordinates) or "
                   "joints (GPI on the joint targets)")  # fmt: skip
    r.add_argument("--object-weight", dest="object_weight", type=float, default=None,
                   help="state: rad of joint motion per m of object position in the "
                   "metric")  # fmt: skip
    r.add_argument("--embed-weight", dest="embed_weight", type=float, default=None,
                   help="pixels: rad per unit of embedding distance (default: the encoder's "
                   "choice on its validation episodes)")  # fmt: skip
    add_run_outputs(r, "folder for an mp4 of the first episode")
    r.set_defaults(func=_cmd_eval_aloha)


def _cmd_eval_aloha(args: argparse.Namespace) -> int:
    require("eval aloha", ("gym_aloha", "dm_control", "h5py"), "aloha")

    encoder = args.encoder or ("segment" if args.obs == "pixels" else None)
    if args.obs == "state" and (args.encoder or args.checkpoint):
        raise ValueError("--encoder, --checkpoint: only with --obs pixels")
    if args.embed_weight is not None and encoder != "action":
        raise ValueError("--embed-weight: only with --obs pixels --encoder action (the "
                         "embedding term; states and the segment encoder have none)")  # fmt: skip
    if encoder == "action":
        require("eval aloha --obs pixels --encoder action", ("torch", "safetensors"), "vision")
        if args.demos is not None:
            raise ValueError("--demos: --encoder action reads its demos from the checkpoint's "
                             "database (--checkpoint)")  # fmt: skip
    else:
        if args.demos is None:
            raise ValueError(f"--demos: --obs {args.obs} needs an ALOHA episode folder "
                             "(`gpi data generate aloha --no-images`)")  # fmt: skip
        if args.checkpoint is not None:
            raise ValueError("--checkpoint: only with --encoder action")
    run_on = executor_options(args, workers=1)  # one MuJoCo env per worker
    protocol, seeds, _, max_steps = resolve_seeds(
        ALOHA_PROTOCOLS, args.protocol, args.seeds, args.seed, args.episodes
    )
    spec = {**demo_task_spec(args, ALOHA_PRESETS), "obs": args.obs, "encoder": encoder,
            "checkpoint": args.checkpoint}  # fmt: skip
    spec.pop("progress")  # ALOHA's demos are a folder: nothing is generated
    return evaluate_and_write("aloha", spec, seeds, args, run_on, n_videos=1,
                               max_steps=max_steps, protocol=protocol)  # fmt: skip
