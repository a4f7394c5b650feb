"""`gpi fit`, `gpi train encoder`, `gpi baseline train`, `gpi sweep`: building policies."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gpi.baselines.diffusion import DPConfig, train_diffusion_policy
from gpi.cli.common import (
    GPI_OPTS,
    add_extra_demos_argument,
    add_gpi_options,
    add_policy_options,
    at_least_one,
    data_path,
    extra_demos,
    extra_demos_spec,
    parse_bool,
    pusht_config,
    require,
)
from gpi.cli.paths import PUSHT_DATA_ALIASES, input_path, output_path
from gpi.data.pusht import load_extra_pusht_demos, load_pusht_lowdim, pusht_zarr_path
from gpi.data.registry import format_names
from gpi.data.robomimic import read_robomimic
from gpi.declared import save_declared
from gpi.encoders.aloha_action import AlohaActionConfig, train_aloha_action_encoder
from gpi.encoders.pose_cnn import PoseConfig, train_pose_encoder
from gpi.encoders.vae import VAEConfig, VAEEncoder, train_vae
from gpi.eval.declared_tune import changed_fields, tune_declared
from gpi.eval.protocols import parse_seed_range
from gpi.eval.sweep import sweep
from gpi.fit import ACTION_KINDS, fit_from_data, spec_from_flags
from gpi.io import write_json
from gpi.spec import TaskSpec
from gpi.tasks.aloha.policy import ALOHA_PRESETS, record_embed_weight
from gpi.tasks.aloha.tune import ALOHA_AXES, FRAME_AXIS, aloha_sweep_task
from gpi.tasks.pusht import (
    PUSHT_PRESETS,
    add_pusht_demos,
    build_pusht_policy,
    pusht_renders,
    save_policy_file,
)
from gpi.tasks.pusht.latent import fit_pca_encoder, latent_database
from gpi.tasks.pusht.tune import PUSHT_PASSES, sweep_pusht
from gpi.tasks.robomimic.env import OBS_KEYS
from gpi.tasks.robomimic.tune import ROBOMIMIC_AXES, robomimic_sweep_task
from gpi.validate import rank_candidates, validate_declared


def _parser_fit(fsub) -> None:
    """`gpi fit pusht`"""
    f = fsub.add_parser("pusht", help="PushT state-based GPI policy")
    f.add_argument("--out", required=True, action=output_path(), help="policy file (.npz)")
    f.add_argument(
        "--data",
        default=None,
        action=input_path(aliases=PUSHT_DATA_ALIASES),
        help="embedded (default), cache, or a .zarr path",
    )
    add_extra_demos_argument(f)
    add_policy_options(f)
    f.set_defaults(func=_cmd_fit)


def _cmd_fit(args: argparse.Namespace) -> int:
    config = pusht_config(args)
    extra = extra_demos(args.extra_demos, args.extra_episodes)
    states, targets = load_pusht_lowdim(data_path(args.data))
    policy = build_pusht_policy(config, states, targets)
    more_s, more_t = load_extra_pusht_demos(extra, args.extra_episodes)
    if more_s:  # appended, the human demos' fit (and distance unit) kept
        add_pusht_demos(policy, config, more_s, more_t)
    data = data_path(args.data)
    save_policy_file(args.out, policy, config, Path(data).resolve() if data else None, extra)
    print(f"{policy.demos_.n_episodes} demos, {policy.demos_.n_states} states")
    print(args.out)
    return 0


def _parse_actuated_args(values):
    if values is None:
        return None
    out = []
    for v in values:
        if v.lower() == "none":
            out.append(None)
            continue
        try:
            i = int(v)
        except ValueError:
            raise ValueError(f"--actuated: {v!r} is neither an index nor 'none'") from None
        if i < 0:  # -1 reads as "none" in a policy file, and as "the last" in Python
            raise ValueError(f"--actuated: {v} is negative; give state indices from 0, "
                             "or 'none' for an action coordinate driving no state one")  # fmt: skip
        out.append(i)
    return out


def _parser_fit_data(sub) -> argparse.ArgumentParser:
    """`gpi fit --data PATH [--spec S.toml] --out FILE` (the `gpi fit` parser)"""
    p = sub.add_parser(
        "fit",
        help="build a policy from demonstrations and save it (npz, no pickle)",
        description="`gpi fit --data PATH --spec S.toml --out F`: GPI on any dataset "
        "(LeRobot v3.0/v2.1, Diffusion Policy zarr, robomimic HDF5, Minari, npz) as the "
        "declaration S says (state parts, action, frame, metric, GPI's parameters, env; "
        "docs: Your own robot). Without --spec the flags declare it: the state keys "
        "concatenated, --actuated, --action-kind, --metric (default one Euclidean term over "
        "the whole state), the world frame. `gpi fit pusht`: the tuned PushT policy.",
    )
    p.add_argument(
        "--data",
        action=input_path(),
        dest="fit_data",
        default=None,
        metavar="PATH",
        help="dataset file or folder (format detected from the files)",
    )
    p.add_argument(
        "--spec",
        action=input_path("file"),
        dest="fit_spec",
        default=None,
        metavar="S.toml",
        help="the task declaration (gpi.TaskSpec as TOML); the GPI flags below change it",
    )
    p.add_argument(
        "--extra-data",
        action=input_path(),
        dest="fit_extra",
        nargs="+",
        default=(),
        metavar="PATH",
        help="more datasets of the same keys, appended after the fit (its distance unit kept)",
    )
    p.add_argument(
        "--format",
        default="auto",
        choices=format_names(),
        help="the dataset's format (default: detected)",
    )
    p.add_argument(
        "--state-key",
        dest="state_keys",
        action="append",
        default=None,
        metavar="K",
        help="without --spec: state array(s), concatenated in order (repeatable); "
        "default: the format's (LeRobot: observation.state)",
    )
    p.add_argument(
        "--action-key",
        default=None,
        metavar="K",
        help="without --spec: action array; default: the format's (LeRobot: action)",
    )
    p.add_argument(
        "--metric",
        default=None,
        metavar="SPEC",
        help="without --spec: terms 'KIND:COORDS[*W][:env]' joined by ';' (kinds: euclidean, "
        "quaternion, angle, axial_angle, cosine; coords: indices, ranges a-b, or "
        "feature names); default: one Euclidean term over the whole state",
    )
    p.add_argument(
        "--actuated",
        nargs="+",
        default=None,
        metavar="I",
        help="without --spec: the state coordinate each action coordinate drives ('none': "
        "none); default: all when sizes match, else by matching feature names",
    )
    p.add_argument(
        "--action-kind",
        choices=ACTION_KINDS,
        default=None,
        help="without --spec: delta (default; actions displace the actuated state) or target "
        "(positions to reach: GPI acts on target − state)",
    )
    add_gpi_options(p)
    p.add_argument("--stop-at-end", dest="stop_at_end", type=parse_bool, default=None,
                   help="zero progression at a demo's last state (true/false)")  # fmt: skip
    p.add_argument(
        "--out",
        dest="fit_out",
        action=output_path(),
        default=None,
        metavar="FILE",
        help="policy file (.npz)",
    )
    p.set_defaults(func=_cmd_fit_data)
    return p


def _cmd_fit_data(args: argparse.Namespace) -> int:

    if args.fit_data is None or args.fit_out is None:
        raise ValueError("fit: give --data PATH and --out FILE (or a task: gpi fit pusht …)")
    params = {f: getattr(args, f) for _, f, _, _ in GPI_OPTS}
    params["stop_at_end"] = args.stop_at_end
    params = {k: v for k, v in params.items() if v is not None}
    if args.fit_spec is not None:
        own = [flag for flag, v in (("--state-key", args.state_keys), ("--action-key",
               args.action_key), ("--metric", args.metric), ("--actuated", args.actuated),
               ("--action-kind", args.action_kind)) if v is not None]  # fmt: skip
        if own:
            raise ValueError(f"--spec: {', '.join(own)} are the declaration's fields; "
                             "write them in the declaration")  # fmt: skip
        spec = TaskSpec.from_toml(args.fit_spec)
        if params:
            spec = spec.replace(**params)
    else:
        spec = spec_from_flags(
            args.fit_data,
            format=args.format,
            state_keys=args.state_keys,
            action_key=args.action_key,
            metric=args.metric,
            actuated=_parse_actuated_args(args.actuated),
            action_kind=args.action_kind or "delta",
            **params,
        )
    ctl = fit_from_data(args.fit_data, spec=spec, format=args.format, extra_data=args.fit_extra)
    save_declared(args.fit_out, ctl)
    src = ctl.policy_.metadata_["source"]
    parts = ", ".join(f"{p.name} ({p.kind}, {p.key})" for p in spec.state)
    print(f"{src['format']}: {src['n_episodes']} episodes, {src['n_steps']} steps"
          + (f" (+{src['n_extra_episodes']} extra)" if src["n_extra_episodes"] else "")
          + f"; state {parts}; action {spec.action.key} ({spec.action.kind}, drives "
          f"{list(spec.action.drives)}); frame {spec.frame.kind}")  # fmt: skip
    print(args.fit_out)
    return 0


def _parser_tune(sub) -> None:
    """`gpi tune --data D --spec S --env ENV_ID --out TUNED.toml`"""
    p = sub.add_parser(
        "tune",
        help="tune a declared task on its env's tune seeds (coordinate descent) → a declaration",
        description="The sweep of `gpi sweep`, for your own task: from the declaration S, "
        "each axis (frame, k, beta, lambda1, lambda2, each metric weight, suppression, "
        "horizon, stop_at_end) is tried on the env's tune seeds with the others held, "
        "the best kept (success, then average max reward). Writes the tuned declaration "
        "and every run (OUT.sweep.json / .md).",
    )
    p.add_argument("--data", dest="tune_data", action=input_path(), required=True, metavar="PATH")
    p.add_argument(
        "--spec", dest="tune_spec", action=input_path("file"), required=True, metavar="S.toml"
    )
    p.add_argument("--env", dest="tune_env", default=None, metavar="ENV_ID",
                   help="Gymnasium env id (default: the declaration's env.id)")  # fmt: skip
    p.add_argument("--seeds", default=None, help="A:B (default: the env's tune protocol)")
    p.add_argument("--workers", type=at_least_one, default=None, help="episodes run at once")
    p.add_argument(
        "--record",
        default=None,
        action=output_path(),
        help="the runs' JSON (default OUT.sweep.json)",
    )
    p.add_argument(
        "--out", dest="tune_out", action=output_path(), required=True, metavar="TUNED.toml"
    )
    p.set_defaults(func=_cmd_tune)


def _cmd_tune(args: argparse.Namespace) -> int:
    spec = TaskSpec.from_toml(args.tune_spec)
    env_id = args.tune_env or spec.env.id
    if not env_id:
        raise ValueError("tune: --env ENV_ID (the declaration names no env.id)")
    seeds = parse_seed_range(args.seeds) if args.seeds else None
    tuned = tune_declared(args.tune_data, spec, env_id, args.tune_out, args.record, seeds=seeds,
                          workers=args.workers)  # fmt: skip
    print(f"tuned: {json.dumps(changed_fields(spec, tuned))}")
    print(args.tune_out)
    return 0


def _parser_validate(sub) -> None:
    """`gpi validate --data D --spec S`"""
    p = sub.add_parser(
        "validate",
        help="held-out demos' action error of a declaration, no simulator (real robots)",
        description="Fit on all but every N-th episode, replay the held-out ones open loop "
        "through the controller and compare its actions with the demonstrator's. With "
        "--rank RECORD: every candidate of a `gpi tune` record scored so, and Spearman's "
        "rho against their closed-loop success.",
    )
    p.add_argument("--data", dest="val_data", action=input_path(), required=True, metavar="PATH")
    p.add_argument(
        "--spec", dest="val_spec", action=input_path("file"), default=None, metavar="S.toml"
    )
    p.add_argument("--every", type=int, default=5, help="hold out one episode in N (5)")
    p.add_argument("--rank", default=None, action=input_path("file"), metavar="RECORD.json",
                   help="a `gpi tune` record: rank its candidates")  # fmt: skip
    p.add_argument("--out", dest="val_out", action=output_path(), default=None, metavar="FILE.json")
    p.set_defaults(func=_cmd_validate)


def _cmd_validate(args: argparse.Namespace) -> int:
    if args.rank:
        record = json.loads(Path(args.rank).read_text())
        out = rank_candidates(args.val_data, record, every=args.every, log=print)
        print(f"{out['n_candidates']} candidates: Spearman rho (−error vs success) "
              f"{out['spearman_rho_success']:.2f}"
              + (f", vs reward {out['spearman_rho_reward']:.2f}"
                 if "spearman_rho_reward" in out else ""))  # fmt: skip
    else:
        if args.val_spec is None:
            raise ValueError("validate: --spec S.toml (or --rank RECORD.json)")
        spec = TaskSpec.from_toml(args.val_spec)
        out = validate_declared(args.val_data, spec, every=args.every)
        print(f"{out['split']['n_heldout']} held-out episodes ({out['n_heldout_steps']} "
              f"steps): action error mean {out['action_error_mean']:.4g} (median "
              f"{out['action_error_median']:.4g}), relative "
              f"{out['relative_error']:.3f}")  # fmt: skip
    if args.val_out:
        write_json(args.val_out, out)
        print(args.val_out)
    return 0


def _cmd_train_encoder_aloha(args: argparse.Namespace) -> int:
    """The action CNN on an ALOHA image dataset, its demo database, and the embedding
    weight chosen on its validation episodes."""

    require("train encoder aloha", ("torch", "safetensors", "h5py"), "vision")
    if args.aloha_task is None or args.data is None:
        raise ValueError("train encoder aloha: give --task transfer-cube|insertion and --data "
                         "an image dataset (`gpi data generate aloha`)")  # fmt: skip
    config = None
    if not args.resume or args.epochs is not None:
        config = AlohaActionConfig() if args.epochs is None else AlohaActionConfig(
            epochs=args.epochs)  # fmt: skip
    budget = None if args.time_budget is None else 60.0 * args.time_budget
    meta = train_aloha_action_encoder(args.data, args.out, config, resume=args.resume,
                                      progress=not args.quiet, task=args.aloha_task,
                                      time_budget_s=budget)  # fmt: skip
    sel = record_embed_weight(args.aloha_task, args.out)
    last = meta["history"][-1]
    print(f"epoch {meta['epoch']}: validation MSE {last['val_loss']:.4f} (standardised), "
          f"median joint error {last['val_joint_error_rad_median']:.4f} rad; embedding weight "
          f"{sel['chosen']:g} (of {sel['weights']})")  # fmt: skip
    if meta.get("stopped"):
        print(meta["stopped"])
    print(args.out)
    return 0


def _parser_train_encoder(tsub) -> None:
    """`gpi train encoder TASK`"""
    t = tsub.add_parser("encoder", help="an image encoder, on a task's demonstrations")
    t.add_argument("for_task", metavar="TASK", choices=["pusht", "aloha"],
                   help="which task's demos: pusht (--kind), aloha (the action CNN, "
                   "--task)")  # fmt: skip
    t.add_argument(
        "--task",
        dest="aloha_task",
        default=None,
        choices=["transfer-cube", "insertion"],
        help="aloha: which task",
    )
    t.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="MIN",
        help="aloha: stop after the epoch that passes MIN minutes (recorded)",
    )
    t.add_argument(
        "--kind",
        choices=["pose", "vae", "pca"],
        default="pose",
        help="pose: image → block pose (MSE); vae: convolutional VAE (its mean is the latent); "
        "pca: PCA of a frozen pose backbone's 2-frame features",
    )
    t.add_argument(
        "--arch",
        choices=["light", "keypoints", "resnet18"],
        default="keypoints",
        help="pose: keypoints (spatial soft-argmax; the shipped default), the first light "
        "CNN, or the paper's ResNet-18",
    )
    t.add_argument(
        "--epochs",
        type=int,
        default=None,
        help="epochs in all (default: pose 8, vae 25, aloha 100)",
    )
    t.add_argument(
        "--backbone",
        action=input_path(aliases=("shipped",)),
        default=None,
        help="pca: the pose checkpoint giving the backbone (default: the shipped one)",
    )
    t.add_argument("--out", required=True, help="checkpoint folder", action=output_path("folder"))
    t.add_argument(
        "--data",
        action=input_path(),
        default=None,
        help="PushT zarr with images (default: the downloaded copy); aloha: an image dataset",
    )
    t.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    t.add_argument(
        "--env-renders",
        type=int,
        default=25650,
        help="also train on this many env renders of random states (default 25650; 0: none)",
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_cmd_train_encoder)


def _cmd_train_encoder(args: argparse.Namespace) -> int:
    require("train encoder", ("torch",), "vision")
    if args.for_task == "aloha":
        return _cmd_train_encoder_aloha(args)
    if args.aloha_task is not None or args.time_budget is not None:
        raise ValueError("--task / --time-budget: only for `gpi train encoder aloha`")
    data = args.data
    if data is None:
        data = str(pusht_zarr_path())
    if args.kind == "vae":
        config = None
        if not args.resume or args.epochs is not None:
            base = VAEConfig()
            config = (
                base
                if args.epochs is None
                else VAEConfig(**{**base.__dict__, "epochs": args.epochs})
            )
        meta = train_vae(data, args.out, config, resume=args.resume, progress=not args.quiet)

        latent_database(VAEEncoder.load(args.out), args.out, data, rebuild=True)  # the demos'
        last = meta["history"][-1]
        print(
            f"epoch {meta['epoch']}: validation negative ELBO {last['val_loss']:.1f} per image "
            f"(reconstruction {last['val_reconstruction']:.1f}, KL {last['val_kl']:.1f})"
        )
        print(args.out)
        return 0
    if args.kind == "pca":
        enc = fit_pca_encoder(data, args.out, backbone=args.backbone)
        print(f"PCA of {enc.window}-frame backbone features to {enc.dim} components: {args.out}")
        return 0

    config = None
    if not args.resume or args.epochs is not None:
        base = {"resnet18": PoseConfig.paper, "keypoints": PoseConfig.keypoints}.get(
            args.arch, PoseConfig
        )()
        config = (
            base if args.epochs is None else PoseConfig(**{**base.__dict__, "epochs": args.epochs})
        )
    extra, source = None, ""
    if args.env_renders:
        # the demos never show most start states: labelled renders of random ones
        extra = pusht_renders(args.env_renders, seed=1)
        source = f"pusht_renders({args.env_renders}, seed=1): gym-pusht renders of random states"
    meta = train_pose_encoder(
        data,
        args.out,
        config,
        resume=args.resume,
        progress=not args.quiet,
        extra=extra,
        extra_source=source,
    )
    last = meta["history"][-1]
    print(
        f"epoch {meta['epoch']}: validation position error "
        f"{last['val_position_error_px_median']:.2f} px, angle "
        f"{last['val_angle_error_deg_median']:.2f} deg (median, held-out episodes)"
    )
    print(args.out)
    return 0


def _parser_sweep(ssub) -> None:
    """`gpi sweep pusht`"""
    s = ssub.add_parser("pusht", help="PushT sweep over frame, K, beta, lambdas, H, weights, ...")
    s.add_argument("--out", required=True, help="sweep record (JSON)", action=output_path())
    s.add_argument("--workers", type=at_least_one, default=None, help="parallel episodes")
    s.add_argument(
        "--passes",
        type=int,
        nargs="+",
        default=[1, 2],
        choices=[1, 2, 3],
        help="coordinate passes to run, in order (default: 1 2; 3: K/β, λ2, suppression "
        "again, for denser data)",
    )
    s.add_argument(
        "--preset", default=None, choices=["default", "tuned"], help="start here (default: default)"
    )
    add_extra_demos_argument(s)
    s.add_argument(
        "--resume",
        action="store_true",
        help="reuse the runs already in --out and continue from its choice",
    )
    s.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
    axes = [axis for p in args.passes for axis in PUSHT_PASSES[p]]
    spec_extra = extra_demos_spec(args)
    start = PUSHT_PRESETS[args.preset] if args.preset else None
    result = sweep_pusht(
        args.out,
        start=start,
        axes=axes,
        workers=args.workers,
        resume=args.resume,
        spec_extra=spec_extra,
    )
    print(json.dumps(result["chosen"], indent=2))
    print(args.out)
    return 0


def _run_config_sweep(args: argparse.Namespace, task, axes, start=None) -> int:

    seeds = parse_seed_range(args.seeds) if args.seeds else None
    result = sweep(task, args.out, start=start, axes=axes, seeds=seeds, workers=args.workers,
                   resume=args.resume)  # fmt: skip
    print(json.dumps(result["chosen"], indent=2))
    print(args.out)
    return 0


def _add_config_sweep_arguments(s: argparse.ArgumentParser, tune_seeds: str) -> None:
    """The options every `_run_config_sweep` command takes."""
    s.add_argument("--n-demos", type=at_least_one, default=None, help="only the first N demos")
    s.add_argument(
        "--seeds", default=None, help=f"A:B within the tune seeds (default: all {tune_seeds})"
    )
    s.add_argument("--out", required=True, help="sweep record (JSON)", action=output_path())
    s.add_argument("--workers", type=at_least_one, default=None, help="parallel episodes")
    s.add_argument("--resume", action="store_true", help="reuse the runs already in --out")


def _parser_sweep_robomimic(ssub) -> None:
    """`gpi sweep robomimic`"""
    s = ssub.add_parser(
        "robomimic", help="robomimic sweep over the attraction frame, K/β, λ2, suppression"
    )
    s.add_argument("--task", required=True, choices=["lift", "can", "square"])
    s.add_argument(
        "--demos",
        default=None,
        action=input_path(),
        help="robomimic HDF5 (default: the scripted set)",
    )
    _add_config_sweep_arguments(s, "300000:300100")
    s.set_defaults(func=_cmd_sweep_robomimic)


def _cmd_sweep_robomimic(args: argparse.Namespace) -> int:
    require("sweep robomimic", ("robosuite", "h5py", "mujoco"), "robomimic")

    task = robomimic_sweep_task(args.task, args.demos, args.n_demos)
    return _run_config_sweep(args, task, ROBOMIMIC_AXES)


def _parser_sweep_aloha(ssub) -> None:
    """`gpi sweep aloha`"""
    s = ssub.add_parser("aloha", help="ALOHA (state) sweep over the horizon, K, λ2, object weight")
    s.add_argument("--task", required=True, choices=["transfer-cube", "insertion"])
    s.add_argument("--demos", required=True, action=input_path(), help="ALOHA episode folder")
    s.add_argument("--axes", nargs="+", default=None,
                   choices=[name for name, _ in ALOHA_AXES + [FRAME_AXIS]],
                   help="these axes, in this order (default: all but the frame)")  # fmt: skip
    s.add_argument("--from-preset", action="store_true",
                   help="start from the task's preset instead of the defaults")  # fmt: skip
    _add_config_sweep_arguments(s, "300000:300050")
    s.set_defaults(func=_cmd_sweep_aloha)


def _cmd_sweep_aloha(args: argparse.Namespace) -> int:
    require("sweep aloha", ("gym_aloha", "dm_control", "h5py"), "aloha")

    task = aloha_sweep_task(args.task, args.demos, args.n_demos)
    axes = ALOHA_AXES
    if args.axes:
        axes = [next(a for a in ALOHA_AXES + [FRAME_AXIS] if a[0] == name) for name in args.axes]
    start = ALOHA_PRESETS[args.task] if args.from_preset else None
    return _run_config_sweep(args, task, axes, start)


def _parser_baseline_train(bsub) -> None:
    """`gpi baseline train dp`"""
    t = bsub.add_parser("train", help="train a baseline policy")
    t.add_argument("policy", choices=["dp"], help="dp: Diffusion Policy (CNN, state-based PushT)")
    t.add_argument(
        "--size",
        choices=["small", "paper"],
        default="small",
        help="small (down dims 64/128/256, trains here) or paper (256/512/1024)",
    )
    t.add_argument("--epochs", type=int, default=None, help="epochs in all (default 100)")
    t.add_argument("--out", required=True, help="checkpoint folder", action=output_path("folder"))
    t.add_argument(
        "--data",
        default=None,
        action=input_path(aliases=PUSHT_DATA_ALIASES),
        help="embedded (default), cache, or a .zarr path",
    )
    t.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument(
        "--robomimic", default=None, metavar="FILE",
        action=input_path("file"),
        help="train on a robomimic HDF5 (low-dim state, 7-D actions) instead of PushT",
    )  # fmt: skip
    t.add_argument("--n-demos", type=at_least_one, default=None, help="robomimic: the first N")
    t.set_defaults(func=_cmd_baseline_train)


def _cmd_baseline_train(args: argparse.Namespace) -> int:
    require("baseline train dp", ("torch", "diffusers"), "baselines")

    config = None
    if not args.resume or args.epochs is not None:
        base = DPConfig.paper() if args.size == "paper" else DPConfig()
        config = (
            base if args.epochs is None else DPConfig(**{**base.__dict__, "epochs": args.epochs})
        )
    if args.robomimic:  # robomimic low-dim state (OBS_KEYS) and the 7-D delta commands
        require("baseline train dp --robomimic", ("h5py",), "robomimic")

        d = read_robomimic(args.robomimic, obs_keys=OBS_KEYS)
        n = args.n_demos or d.n_episodes
        states, targets = d.observations[:n], [np.clip(a, -1, 1) for a in d.actions[:n]]
        meta = train_diffusion_policy(states, targets, args.out, config, resume=args.resume,
                                      progress=not args.quiet, observe=None)  # fmt: skip
    else:
        states, targets = load_pusht_lowdim(data_path(args.data))
        meta = train_diffusion_policy(
            states, targets, args.out, config, resume=args.resume, progress=not args.quiet
        )
    last = meta["history"][-1]
    print(f"epoch {meta['epoch']}: validation noise MSE {last['val_loss']:.4f} (held-out episodes)")
    print(args.out)
    return 0


def add_parsers(sub) -> None:
    _parser_tune(sub)
    _parser_validate(sub)
    p = _parser_fit_data(sub)
    fsub = p.add_subparsers(dest="task", metavar="[TASK]", required=False)
    _parser_fit(fsub)

    p = sub.add_parser("train", help="train an encoder for pixel observations (extra vision)")
    tsub = p.add_subparsers(dest="what", required=True)
    _parser_train_encoder(tsub)

    p = sub.add_parser("baseline", help="train a baseline on the demos (extra baselines)")
    bsub = p.add_subparsers(dest="what", required=True)
    _parser_baseline_train(bsub)

    p = sub.add_parser("sweep", help="tune a task's options on its tune seeds (coordinate descent)")
    ssub = p.add_subparsers(dest="task", metavar="TASK", required=True)
    _parser_sweep(ssub)
    _parser_sweep_robomimic(ssub)
    _parser_sweep_aloha(ssub)
