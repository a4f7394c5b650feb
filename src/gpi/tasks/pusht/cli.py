"""`gpi eval pusht`: the task's own command line (registered in `gpi.registry`)."""

from __future__ import annotations

import argparse
import sys

from gpi.cli.common import (
    POLICY_OPTS,
    add_extra_demos_argument,
    add_policy_options,
    add_seed_arguments,
    at_least_one,
    data_path,
    executor_options,
    extra_demos_spec,
    policy_file_overrides,
    pusht_config,
    pusht_demos,
    pusht_preset,
    require,
)
from gpi.cli.paths import PUSHT_DATA_ALIASES, input_path
from gpi.cli.runs import (
    add_vector_run_arguments,
    evaluate_or_record,
    record_after,
)
from gpi.data.pusht import PUSHT_DEMOS
from gpi.eval.harness import format_summary
from gpi.eval.protocols import resolve_seeds
from gpi.io import write_json
from gpi.tasks.pusht.protocols import DEMO_SEEDS, PUSHT_PROTOCOLS

__all__ = ["add_eval_parser"]


def add_eval_parser(esub) -> None:
    """`gpi eval pusht`"""
    e = esub.add_parser("pusht", help="PushT (gym-pusht), Diffusion Policy's initial states")
    e.add_argument(
        "--obs",
        default="state",
        choices=["state", "pixels"],
        help="state, or pixels (96x96 image + agent position, through --encoder)",
    )
    e.add_argument(
        "--encoder",
        default=None,
        choices=["segment", "pose", "vae", "pca"],
        help="pixels → block pose: segment (colour mask + moments, calibrated on env renders) "
        "or pose (learned CNN head); pixels → latent: vae or pca (frozen pose backbone, "
        "2 frames); the last three need extra vision (default segment; --obs pixels only)",
    )
    e.add_argument(
        "--checkpoint",
        default=None,
        action=input_path(aliases=("shipped",)),
        help="encoder folder (default: the one shipped)",
    )
    e.add_argument(
        "--policy",
        default="gpi",
        choices=["gpi", "knn", "dp"],
        help="gpi; knn (softmax-weighted k nearest states' actions: GPI's ablation); "
        "dp (Diffusion Policy checkpoint from `gpi baseline train dp`, with --checkpoint)",
    )
    e.add_argument(
        "--sampler", default=None, choices=["ddim10", "ddpm100"],
        help="dp: the sampler (default ddim10)"
    )
    e.add_argument(
        "--protocol",
        default=None,
        choices=["dp", "paper", "tune", "heldout", "lerobot"],
        help="named protocol (default dp; lerobot: lerobot-eval's seeds 1000..1049 and its "
        "reset, gym-pusht's reset(seed=s))",
    )
    add_seed_arguments(e, "A:B, env seeds A..B-1", "number of episodes (with --seed)")
    e.add_argument(
        "--policy-seeds", type=at_least_one, default=None, help="policy seeds per env seed"
    )
    e.add_argument("--max-steps", type=at_least_one, default=None, help="override the step limit")
    e.add_argument(
        "--policy-file",
        default=None,
        action=input_path("file"),
        help="evaluate a policy saved by `gpi fit`",
    )
    e.add_argument(
        "--data",
        action=input_path(aliases=PUSHT_DATA_ALIASES),
        default=None,
        help="demos: embedded (default), cache (downloaded copy) or a .zarr path",
    )
    e.add_argument(
        "--demos",
        default=None,
        choices=list(PUSHT_DEMOS),
        help="human+generated (the human demos and the generated set shipped in gpi: the "
        "default for GPI on states without --preset, with the generated preset) or human "
        "(the default with another --preset, pixels, baselines and policy files)",
    )
    add_extra_demos_argument(e)
    add_vector_run_arguments(e)
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    add_policy_options(e)
    e.set_defaults(func=_cmd_eval)


def _cmd_eval(args: argparse.Namespace) -> int:
    # everything a worker would fail on, said before any worker starts
    require("eval pusht", ("gymnasium", "gym_pusht", "pymunk"), "pusht")
    if args.obs == "state" and args.encoder is not None:
        raise ValueError("--encoder: only with --obs pixels (state observations need none)")
    if args.obs == "pixels":
        args.encoder = args.encoder or "segment"
        if args.encoder != "segment":
            require(f"eval pusht --encoder {args.encoder}", ("torch", "safetensors"), "vision")
    if args.policy == "dp":
        require("eval pusht --policy dp", ("torch", "diffusers"), "baselines")
    # an option that would not act is refused, naming what it needs
    reads = {"knn": {"k", "beta", "frame", "w_agent", "w_block", "w_angle"}, "dp": set()}
    if args.policy in reads:  # the baselines read a few of GPI's fields, or none
        unread = [flag for flag, field, _, _ in POLICY_OPTS
                  if getattr(args, field, None) is not None and field not in reads[args.policy]]
        if unread:
            raise ValueError(f"{', '.join(unread)}: --policy {args.policy} does not read "
                             f"{'it' if len(unread) == 1 else 'them'}")  # fmt: skip
    if args.sampler is not None and args.policy != "dp":
        raise ValueError("--sampler: only with --policy dp (the diffusion baseline's sampler)")
    if args.w_latent is not None and args.encoder not in ("vae", "pca"):
        raise ValueError("--w-latent: only with --obs pixels --encoder vae|pca (a latent)")
    if args.checkpoint is not None and args.policy != "dp" and args.obs == "state":
        raise ValueError("--checkpoint: with --policy dp or a pixel encoder; states need none")
    run_on = executor_options(args)
    protocol, seeds, policy_seeds, max_steps = resolve_seeds(
        PUSHT_PROTOCOLS, args.protocol, args.seeds, args.seed, args.episodes, args.policy_seeds
    )
    if seeds[0] < DEMO_SEEDS.stop and seeds[1] > DEMO_SEEDS.start:
        print("warning: seeds 0..205 are the demos' own initial states", file=sys.stderr)
    args.demos = pusht_demos(args)
    if args.policy_file:
        spec = {"policy_file": args.policy_file, "overrides": policy_file_overrides(args)}
    else:
        spec = {"config": pusht_config(args).to_dict(), "data": data_path(args.data)}
        spec["preset"] = pusht_preset(args)
    spec["demos"] = args.demos
    spec["obs"] = args.obs
    spec["policy"] = args.policy
    if args.io_dtype != "float64":  # recorded only where it is not the default
        spec["io_dtype"] = args.io_dtype
    spec["reset"] = PUSHT_PROTOCOLS[args.protocol or "dp"].reset
    spec.update(extra_demos_spec(args))
    if args.policy == "dp":
        spec["checkpoint"], spec["sampler"] = args.checkpoint, args.sampler or "ddim10"
    if args.obs == "pixels":
        spec["encoder"] = args.encoder
        spec["checkpoint"] = args.checkpoint
    result = evaluate_or_record(
        "pusht",
        spec,
        seeds,
        args,
        policy_seeds=policy_seeds,
        max_steps=max_steps if args.max_steps is None else args.max_steps,
        protocol=protocol,
        video_dir=args.video,
        progress=not args.quiet,
        envs=args.envs,
        **run_on,
    )
    if result is None:
        return 0
    print(format_summary(result))  # first: a failed write loses nothing on screen
    if args.out:
        write_json(args.out, result)
        print(args.out)
    record_after("pusht", spec, result, args)
    return 0
