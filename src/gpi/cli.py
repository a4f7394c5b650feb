"""`gpi` command line: parse, call the library, print. Heavy imports stay inside commands."""

from __future__ import annotations

import argparse
import json
import sys


def _cmd_example2d(args: argparse.Namespace) -> int:
    from gpi.examples.y2d import run_example2d

    metrics = run_example2d(
        args.out,
        steps=args.steps,
        k=args.k,
        beta=args.beta,
        lambda1=args.lambda1,
        lambda2=args.lambda2,
    )
    for name, rows in metrics["rollouts"].items():
        ends = ", ".join(f"{r['branch']}({r['final_distance']:.3f})" for r in rows)
        print(f"{name:>24}: {ends}")
    print(args.out)
    return 0


def _cmd_version(args: argparse.Namespace) -> int:
    import gpi

    print(gpi.__version__)
    return 0


def _cmd_download(args: argparse.Namespace) -> int:
    from gpi.data.pusht import download_pusht

    path = download_pusht(dest=args.dest, source=args.source, quiet=args.quiet)
    print(path)
    return 0


def _cmd_generate_maze(args: argparse.Namespace) -> int:
    _require("data generate maze", ("gymnasium_robotics", "mujoco"), "maze")
    from gpi.tasks.maze import generate_maze_demos

    demos = generate_maze_demos(
        args.maze,
        n_episodes=args.episodes,
        n_steps=args.steps,
        seed=args.seed,
        action_noise=args.action_noise,
        progress=not args.quiet,
    )
    demos.save(args.out)
    print(f"{len(demos.states)} demos, {demos.n_steps} steps: {args.out}")
    if args.minari:
        dataset = demos.to_minari(args.minari)
        print(f"minari dataset {args.minari}: {dataset.total_episodes} episodes")
    return 0


def _cmd_generate_adroit(args: argparse.Namespace) -> int:
    _require("data generate adroit", ("gymnasium_robotics", "mujoco"), "adroit")
    from gpi.tasks.adroit import generate_adroit_demos

    demos = generate_adroit_demos(
        args.task,
        args.episodes,
        seed=args.seed,
        noise=args.noise,
        keep_failed=args.keep_failed,
        progress=not args.quiet,
    )
    demos.save(args.out)
    print(
        f"{len(demos.observations)} episodes ({int(demos.success.sum())} successful, "
        f"{demos.meta['attempts']} run), {demos.n_steps} steps: {args.out}"
    )
    return 0


def _seed_options(args: argparse.Namespace, first: int, episodes: int) -> tuple[int, int]:
    """--seeds A:B, or --seed S --episodes N (either may be left to its default)."""
    from gpi.eval.protocols import parse_seed_range

    if args.seeds is not None and (args.seed is not None or args.episodes is not None):
        raise ValueError("--seeds: give either --seeds A:B or --seed S --episodes N, not both")
    if args.seeds is not None:
        return parse_seed_range(args.seeds)
    start = first if args.seed is None else args.seed
    return start, start + (episodes if args.episodes is None else args.episodes)


def _add_seed_arguments(p: argparse.ArgumentParser, seeds: str, episodes: str) -> None:
    """--seeds A:B | --seed S --episodes N, read back by `_seed_options` (or, for
    PushT, `resolve_seeds`)."""
    p.add_argument("--seeds", default=None, help=seeds)
    p.add_argument("--seed", type=int, default=None, help="first seed (with --episodes)")
    p.add_argument("--episodes", type=_at_least_one, default=None, help=episodes)


# Adroit evaluation seeds start far above any generation seed (generation uses
# 0, 1, … by default: 5,000 episodes take about 6,000 seeds).
ADROIT_EVAL_SEED = 1_000_000


def _cmd_eval_adroit(args: argparse.Namespace) -> int:
    _require("eval adroit", ("gymnasium_robotics", "mujoco"), "adroit")
    _check_out(args.out)
    from gpi.eval.harness import evaluate, format_summary
    from gpi.io import write_json
    from gpi.tasks.adroit import AdroitConfig, default_adroit_demos

    seeds = _seed_options(args, first=ADROIT_EVAL_SEED, episodes=100)
    fields = {k: getattr(args, k) for k in AdroitConfig.__dataclass_fields__}
    spec = {
        "task": args.task,
        "policy": args.policy,
        "demos": args.demos,
        "n_demos": args.n_demos,
        "config": {k: v for k, v in fields.items() if v is not None},
        "render": args.video is not None,
    }
    if args.policy == "gpi" and args.demos is None:
        default_adroit_demos(args.task, args.n_demos or 1000, progress=not args.quiet)  # cache
    artifacts: list = []
    r = evaluate(
        "adroit",
        spec,
        seeds,
        max_steps=200,
        workers=1,  # one MuJoCo env; episodes are cheap beside the policy build
        video_dir=args.video,
        n_videos=2,
        progress=not args.quiet,
        artifacts=artifacts,
    )
    print(format_summary(r))
    if args.out:
        write_json(args.out, r)
    for path in (args.out, *(a["_video"] for a in artifacts if "_video" in a)):
        if path:
            print(path)
    return 0


def _cmd_eval_maze(args: argparse.Namespace) -> int:
    _require("eval maze", ("gymnasium_robotics", "mujoco"), "maze")
    _check_out(args.out)
    from gpi.eval.harness import evaluate, format_summary
    from gpi.io import write_json
    from gpi.tasks.maze import default_maze_demos, default_maze_demos_path, draw_maze

    seeds = _seed_options(args, first=0, episodes=100)
    demos = args.demos
    if demos is None:  # generated once and cached, then read by the runner
        default_maze_demos(args.maze, paper_scale=args.paper_scale, progress=not args.quiet)
        demos = str(default_maze_demos_path(args.maze, args.paper_scale))
    spec = {"maze": args.maze, "demos": demos, "perturb": args.perturb, "follow": args.follow}
    artifacts: list = []
    r = evaluate(
        "maze",
        spec,
        seeds,
        max_steps=None,  # the env's own step limit
        workers=1,
        video_dir=args.video,
        n_videos=4,
        progress=not args.quiet,
        artifacts=artifacts,
    )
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
    return 0


# -- PushT policy options -------------------------------------------------------------
def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


_POLICY_OPTS = [
    # (flag, PushTConfig field, type, help)
    ("--frame", "frame", str, "relative (block frame, appendix C.1) or absolute"),
    ("--k", "k", int, "nearest demos composed"),
    ("--beta", "beta", float, "softmax temperature (per demo step of distance)"),
    ("--lambda1", "lambda1", float, "progression weight"),
    ("--lambda2", "lambda2", float, "attraction weight (fraction of the gap per step)"),
    ("--projection", "projection", str, "curve (exact polyline projection) or sample"),
    ("--stop-at-end", "stop_at_end", _bool, "zero progression at a demo's last state (true/false)"),
    ("--backend", "backend", str, "search: auto, numpy, brute, blocks (numba), tree, ann"),
    ("--w-agent", "w_agent", float, "weight of the agent distance (/512)"),
    ("--w-block", "w_block", float, "weight of the block distance (/512)"),
    ("--w-angle", "w_angle", float, "weight of the block angle distance (/pi)"),
    ("--w-latent", "w_latent", float, "weight of the latent cosine distance (vae, pca)"),
    ("--horizon", "horizon", int, "action horizon H (1: reactive)"),
    ("--smoothing", "smoothing", float, "first-order smoothing alpha (1: off)"),
    ("--noise-start", "noise_start", float, "query noise sigma at the start (normalised units)"),
    ("--noise-end", "noise_end", float, "query noise sigma after annealing"),
    ("--noise-steps", "noise_steps", int, "steps over which sigma is annealed"),
    ("--subsample", "subsample", float, "fraction of demos visible per query (<= 1)"),
    ("--suppress-steps", "suppress_steps", int, "exclude pairs used in the last M queries"),
]


def _add_policy_options(p: argparse.ArgumentParser) -> None:
    from gpi.tasks.pusht import PUSHT_PRESETS

    g = p.add_argument_group("policy options (override the preset)")
    g.add_argument(
        "--preset",
        default=None,
        choices=sorted(PUSHT_PRESETS),
        help="starting configuration (default: tuned, chosen by the tune sweep; with a latent "
        "encoder: latent, the paper's settings)",
    )
    for flag, _, typ, help_ in _POLICY_OPTS:
        g.add_argument(flag, type=typ, default=None, help=help_)


def _pusht_config(args: argparse.Namespace):
    from gpi.tasks.pusht import PUSHT_PRESETS

    changes = {field: getattr(args, field) for _, field, _, _ in _POLICY_OPTS}
    changes = {k: v for k, v in changes.items() if v is not None}
    preset = args.preset
    if preset is None:
        latent = getattr(args, "obs", "state") == "pixels" and args.encoder in ("vae", "pca")
        preset = "latent" if latent else "tuned"
    return PUSHT_PRESETS[preset].replace(**changes)


def _cmd_fit(args: argparse.Namespace) -> int:
    from gpi.data.pusht import load_pusht_lowdim
    from gpi.tasks.pusht import build_pusht_policy, save_policy_file

    config = _pusht_config(args)
    states, targets = load_pusht_lowdim(_data_path(args.data))
    policy = build_pusht_policy(config, states, targets)
    save_policy_file(args.out, policy, config)
    print(f"{policy.demos_.n_episodes} demos, {policy.demos_.n_states} states")
    print(args.out)
    return 0


def _data_path(data: str | None):
    """None/'embedded': the demos shipped in gpi; 'cache': the downloaded copy; else a path."""
    if data in (None, "embedded"):
        return None
    if data == "cache":
        from gpi.data.pusht import pusht_zarr_path

        return str(pusht_zarr_path())
    return data


def _at_least_one(text: str) -> int:
    """argparse type: an integer >= 1 (a count of steps, workers, envs, episodes)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def _check_out(path: str | None) -> None:
    """Fail before an evaluation, not after it, when its output cannot be written."""
    import os
    import tempfile
    from pathlib import Path

    if not path:
        return
    out = Path(path)
    if out.is_dir():
        raise ValueError(f"--out {path}: is a folder; expected a file path")
    parent = out.parent
    for p in (parent, *parent.parents):
        if p.exists() and not p.is_dir():
            raise ValueError(f"--out {path}: {p} is a file, not a folder")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".gpi-write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"--out {path}: cannot write there ({exc.strerror or exc})") from None


def _require(command: str, modules: tuple[str, ...], extra: str) -> None:
    """A clear error when an optional dependency of `command` is missing."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise ValueError(
            f"{command}: needs {' and '.join(missing)}; pip install 'gpi-imitation[{extra}]'"
        )


def _cmd_train_encoder(args: argparse.Namespace) -> int:
    _require("train encoder", ("torch",), "vision")
    data = args.data
    if data is None:
        from gpi.data.pusht import pusht_zarr_path

        data = str(pusht_zarr_path())
    if args.kind == "vae":
        from gpi.encoders.vae import VAEConfig, train_vae

        config = None
        if not args.resume or args.epochs is not None:
            base = VAEConfig()
            config = (
                base
                if args.epochs is None
                else VAEConfig(**{**base.__dict__, "epochs": args.epochs})
            )
        meta = train_vae(data, args.out, config, resume=args.resume, progress=not args.quiet)
        from gpi.encoders.vae import VAEEncoder
        from gpi.tasks.pusht.latent import latent_database

        latent_database(VAEEncoder.load(args.out), args.out, data, rebuild=True)  # the demos'
        last = meta["history"][-1]
        print(
            f"epoch {meta['epoch']}: validation negative ELBO {last['val_loss']:.1f} per image "
            f"(reconstruction {last['val_reconstruction']:.1f}, KL {last['val_kl']:.1f})"
        )
        print(args.out)
        return 0
    if args.kind == "pca":
        from gpi.tasks.pusht.latent import fit_pca_encoder

        enc = fit_pca_encoder(data, args.out, backbone=args.backbone)
        print(f"PCA of {enc.window}-frame backbone features to {enc.dim} components: {args.out}")
        return 0
    from gpi.encoders.pose_cnn import PoseConfig, train_pose_encoder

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
        from gpi.tasks.pusht import pusht_renders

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


def _cmd_eval(args: argparse.Namespace) -> int:
    from gpi.eval.harness import evaluate, format_summary
    from gpi.eval.protocols import DEMO_SEEDS, resolve_seeds
    from gpi.io import write_json

    # everything a worker would fail on, said before any worker starts
    _require("eval pusht", ("gymnasium", "gym_pusht", "pymunk"), "pusht")
    if args.obs == "state" and args.encoder is not None:
        raise ValueError("--encoder: only with --obs pixels (state observations need none)")
    if args.obs == "pixels":
        args.encoder = args.encoder or "segment"
        if args.encoder != "segment":
            _require(f"eval pusht --encoder {args.encoder}", ("torch", "safetensors"), "vision")
    if args.policy == "dp":
        _require("eval pusht --policy dp", ("torch", "diffusers"), "baselines")
    _check_out(args.out)
    protocol, seeds, policy_seeds, max_steps = resolve_seeds(
        args.protocol, args.seeds, args.seed, args.episodes, args.policy_seeds
    )
    if seeds[0] < DEMO_SEEDS.stop and seeds[1] > DEMO_SEEDS.start:
        print("warning: seeds 0..205 are the demos' own initial states", file=sys.stderr)
    if args.policy_file:
        spec = {"policy_file": args.policy_file}
    else:
        spec = {"config": _pusht_config(args).to_dict(), "data": _data_path(args.data)}
    spec["obs"] = args.obs
    spec["policy"] = args.policy
    if args.policy == "dp":
        spec["checkpoint"], spec["sampler"] = args.checkpoint, args.sampler
    if args.obs == "pixels":
        spec["encoder"] = args.encoder
        spec["checkpoint"] = args.checkpoint
    result = evaluate(
        "pusht",
        spec,
        seeds,
        policy_seeds=policy_seeds,
        max_steps=max_steps if args.max_steps is None else args.max_steps,
        protocol=protocol,
        workers=args.workers,
        video_dir=args.video,
        progress=not args.quiet,
        envs=args.envs,
    )
    print(format_summary(result))  # first: a failed write loses nothing on screen
    if args.out:
        write_json(args.out, result)
        print(args.out)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from gpi.eval.sweep import PUSHT_PASSES, sweep_pusht

    axes = [axis for p in args.passes for axis in PUSHT_PASSES[p]]
    result = sweep_pusht(args.out, axes=axes, workers=args.workers, resume=args.resume)
    print(json.dumps(result["chosen"], indent=2))
    print(args.out)
    return 0


def _cmd_baseline_train(args: argparse.Namespace) -> int:
    _require("baseline train dp", ("torch", "diffusers"), "baselines")
    from gpi.baselines.diffusion import DPConfig, train_diffusion_policy
    from gpi.data.pusht import load_pusht_lowdim

    config = None
    if not args.resume or args.epochs is not None:
        base = DPConfig.paper() if args.size == "paper" else DPConfig()
        config = (
            base if args.epochs is None else DPConfig(**{**base.__dict__, "epochs": args.epochs})
        )
    states, targets = load_pusht_lowdim(_data_path(args.data))
    meta = train_diffusion_policy(
        states, targets, args.out, config, resume=args.resume, progress=not args.quiet
    )
    last = meta["history"][-1]
    print(f"epoch {meta['epoch']}: validation noise MSE {last['val_loss']:.4f} (held-out episodes)")
    print(args.out)
    return 0


def _cmd_bench_engine(args: argparse.Namespace) -> int:
    from gpi.bench.engine import run_engine_bench
    from gpi.io import write_json

    _check_out(args.json)
    result = run_engine_bench([None, *args.src])
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from gpi.bench.latency import run_latency_bench
    from gpi.io import write_json

    result = run_latency_bench(large=args.large, calls=args.calls)
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _cmd_bench_compare(args: argparse.Namespace) -> int:
    _require("bench compare", ("torch", "diffusers"), "baselines")
    from gpi.bench.compare import format_compare, run_compare
    from gpi.io import write_json

    result = run_compare(
        episodes=args.episodes,
        dp_checkpoint=args.dp_checkpoint,
        calls=args.calls,
        dp_calls=args.dp_calls,
    )
    print(format_compare(result))
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from gpi.eval.report import write_report

    for path in args.results:
        try:
            with open(path) as f:
                r = json.load(f)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: not a readable JSON file ({exc})") from None
        missing = [
            k
            for k in ("task", "n_episodes", "per_episode")
            if not isinstance(r, dict) or k not in r
        ]
        if missing:
            raise ValueError(f"{path}: not a gpi results file (no {', '.join(missing)})")

    text = write_report(
        args.results, out=args.out, readme=args.readme, bench=args.bench, compare=args.compare
    )
    print(text)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpi",
        description="Geometry-aware Policy Imitation: training-free policies from demonstrations.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")

    p = sub.add_parser(
        "example2d",
        help="the paper's 2D Y example: demos, energy, flow fields, rollouts (PNG + JSON)",
        description="Write the four panels of the paper's Figure 2 and metrics.json.",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--steps", type=int, default=120, help="rollout steps (default 120)")
    p.add_argument("--k", type=int, default=3, help="nearest demos composed (default 3)")
    p.add_argument("--beta", type=float, default=1.0, help="softmax temperature (default 1)")
    p.add_argument("--lambda1", type=float, default=1.0, help="progression weight (default 1)")
    p.add_argument("--lambda2", type=float, default=0.5, help="attraction weight (default 0.5)")
    p.set_defaults(func=_cmd_example2d)

    p = sub.add_parser("data", help="fetch and verify datasets (PushT demonstrations)")
    dsub = p.add_subparsers(dest="data_command", metavar="DATASET", required=True)
    d = dsub.add_parser("download", help="download, verify and install a dataset")
    d.add_argument("dataset", choices=["pusht"], help="which dataset")
    d.add_argument(
        "--dest", default=None, help="data folder (default: $GPI_DATA_DIR or ~/.cache/gpi)"
    )
    d.add_argument(
        "--source",
        default=None,
        help="URL, pusht.zip, a folder holding the .zarr, or the .zarr itself "
        "(default: Diffusion Policy's published pusht.zip)",
    )
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_cmd_download)
    gen = dsub.add_parser(
        "generate", help="generate demonstrations with a scripted or expert policy"
    )
    gsub = gen.add_subparsers(dest="dataset", metavar="DATASET", required=True)
    g = gsub.add_parser("maze", help="PointMaze legs from D4RL's waypoint demonstrator")
    g.add_argument("--maze", required=True, choices=["umaze", "medium", "large"])
    g.add_argument("--episodes", type=int, default=None, help="number of demonstration legs")
    g.add_argument("--steps", type=int, default=None, help="or: total steps (D4RL: 1000000)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--action-noise", type=float, default=0.0, help="σ of Gaussian action noise")
    g.add_argument("--out", required=True, help="demonstration file (.npz)")
    g.add_argument(
        "--minari", default=None, help="also write a Minari dataset with this id (needs minari)"
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate_maze)
    g = gsub.add_parser("adroit", help="Adroit hand episodes from the DAPG expert policies")
    g.add_argument("--task", required=True, choices=["door", "hammer", "pen", "relocate"])
    g.add_argument("--episodes", type=int, required=True, help="episodes to keep")
    g.add_argument("--seed", type=int, default=0, help="first env seed (and the noise seed)")
    g.add_argument(
        "--noise",
        default="sampled",
        choices=["sampled", "mean"],
        help="sampled (D4RL: the expert's Gaussian) or its mean",
    )
    g.add_argument("--keep-failed", action="store_true", help="keep unsuccessful episodes too")
    g.add_argument("--out", required=True, help="demonstration file (.npz)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate_adroit)

    p = sub.add_parser("eval", help="evaluate a policy on a benchmark protocol → results.json")
    esub = p.add_subparsers(dest="task", metavar="TASK", required=True)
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
    e.add_argument("--checkpoint", default=None, help="encoder folder (default: the one shipped)")
    e.add_argument(
        "--policy",
        default="gpi",
        choices=["gpi", "knn", "dp"],
        help="gpi; knn (softmax-weighted k nearest states' actions: GPI's ablation); "
        "dp (Diffusion Policy checkpoint from `gpi baseline train dp`, with --checkpoint)",
    )
    e.add_argument(
        "--sampler", default="ddim10", choices=["ddim10", "ddpm100"], help="dp: the sampler"
    )
    e.add_argument(
        "--protocol",
        default=None,
        choices=["dp", "paper", "tune", "heldout"],
        help="named protocol (default dp)",
    )
    _add_seed_arguments(e, "A:B, env seeds A..B-1", "number of episodes (with --seed)")
    e.add_argument(
        "--policy-seeds", type=_at_least_one, default=None, help="policy seeds per env seed"
    )
    e.add_argument("--max-steps", type=_at_least_one, default=None, help="override the step limit")
    e.add_argument("--policy-file", default=None, help="evaluate a policy saved by `gpi fit`")
    e.add_argument(
        "--data",
        default=None,
        help="demos: embedded (default), cache (downloaded copy) or a .zarr path",
    )
    e.add_argument("--out", default=None, help="write results.json here")
    e.add_argument("--video", default=None, help="write one mp4 per episode into this folder")
    e.add_argument(
        "--workers", type=_at_least_one, default=None, help="parallel episodes (default: cores)"
    )
    e.add_argument(
        "--envs",
        type=_at_least_one,
        default=1,
        help="envs per worker stepped together, one batched policy call per step (default 1)",
    )
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_policy_options(e)
    e.set_defaults(func=_cmd_eval)

    p = sub.add_parser(
        "fit", help="build a policy from demonstrations and save it (npz, no pickle)"
    )
    fsub = p.add_subparsers(dest="task", metavar="TASK", required=True)
    f = fsub.add_parser("pusht", help="PushT state-based GPI policy")
    f.add_argument("--out", required=True, help="policy file (.npz)")
    f.add_argument("--data", default=None, help="embedded (default), cache, or a .zarr path")
    _add_policy_options(f)
    f.set_defaults(func=_cmd_fit)

    p = sub.add_parser("train", help="train an encoder for pixel observations (extra vision)")
    tsub = p.add_subparsers(dest="what", required=True)
    t = tsub.add_parser("encoder", help="an image encoder, on a task's demonstrations")
    t.add_argument("task", choices=["pusht"], help="which task's demos")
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
        "--epochs", type=int, default=None, help="epochs in all (default: pose 8, vae 25)"
    )
    t.add_argument(
        "--backbone",
        default=None,
        help="pca: the pose checkpoint giving the backbone (default: the shipped one)",
    )
    t.add_argument("--out", required=True, help="checkpoint folder")
    t.add_argument(
        "--data", default=None, help="PushT zarr with images (default: the downloaded copy)"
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

    m = esub.add_parser("maze", help="2D PointMaze: plan a demo suffix, follow it with GPI")
    m.add_argument("--maze", required=True, choices=["umaze", "medium", "large"])
    _add_seed_arguments(m, "A:B, pair seeds A..B-1", "pairs (default 100)")
    m.add_argument("--demos", default=None, help="from `gpi data generate maze` (default: cached)")
    m.add_argument("--paper-scale", action="store_true", help="default demos of 1M steps")
    m.add_argument("--perturb", action="store_true", help="kick the agent a third of the way")
    m.add_argument(
        "--follow", default="gpi", choices=["gpi", "replay"], help="closed loop or open-loop replay"
    )
    m.add_argument("--out", default=None, help="results.json")
    m.add_argument("--video", default=None, help="folder for the figure of a few pairs")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=_cmd_eval_maze)

    a = esub.add_parser(
        "adroit", help="Adroit hand (Door, Pen, Hammer, Relocate) from expert demos"
    )
    a.add_argument("--task", required=True, choices=["door", "hammer", "pen", "relocate"])
    _add_seed_arguments(
        a, f"A:B, env seeds A..B-1 (default {ADROIT_EVAL_SEED}:+100)", "episodes (default 100)"
    )
    a.add_argument(
        "--demos",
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
    a.add_argument(
        "--k", type=int, default=None, help="nearest demos composed (default: the task's preset)"
    )
    a.add_argument("--beta", type=float, default=None, help="softmax temperature")
    a.add_argument("--lambda1", type=float, default=None, help="progression weight")
    a.add_argument("--lambda2", type=float, default=None, help="attraction weight")
    a.add_argument(
        "--object-weight",
        dest="object_weight",
        type=float,
        default=None,
        help="weight of the non-joint coordinates in the metric",
    )
    a.add_argument("--projection", default=None, choices=["sample", "curve"])
    a.add_argument(
        "--suppress-steps",
        dest="suppress_steps",
        type=int,
        default=None,
        help="leave out the demo states used in the last M queries (0: off)",
    )
    a.add_argument("--backend", default=None, help="search: auto, numpy, brute, blocks, tree, ann")
    a.add_argument("--out", default=None, help="results.json")
    a.add_argument("--video", default=None, help="folder for mp4s of the first two episodes")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.set_defaults(func=_cmd_eval_adroit)

    p = sub.add_parser("baseline", help="train a baseline on the demos (extra baselines)")
    bsub = p.add_subparsers(dest="what", required=True)
    t = bsub.add_parser("train", help="train a baseline policy")
    t.add_argument("policy", choices=["dp"], help="dp: Diffusion Policy (CNN, state-based PushT)")
    t.add_argument(
        "--size",
        choices=["small", "paper"],
        default="small",
        help="small (down dims 64/128/256, trains here) or paper (256/512/1024)",
    )
    t.add_argument("--epochs", type=int, default=None, help="epochs in all (default 100)")
    t.add_argument("--out", required=True, help="checkpoint folder")
    t.add_argument("--data", default=None, help="embedded (default), cache, or a .zarr path")
    t.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_cmd_baseline_train)

    p = sub.add_parser("sweep", help="tune a task's options on its tune seeds (coordinate descent)")
    ssub = p.add_subparsers(dest="task", metavar="TASK", required=True)
    s = ssub.add_parser("pusht", help="PushT sweep over frame, K, beta, lambdas, H, weights, ...")
    s.add_argument("--out", required=True, help="sweep record (JSON)")
    s.add_argument("--workers", type=_at_least_one, default=None, help="parallel episodes")
    s.add_argument(
        "--passes",
        type=int,
        nargs="+",
        default=[1, 2],
        choices=[1, 2],
        help="coordinate passes to run, in order (default: 1 2)",
    )
    s.add_argument(
        "--resume",
        action="store_true",
        help="reuse the runs already in --out and continue from its choice",
    )
    s.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("report", help="results.json files → markdown table (docs/results.md)")
    p.add_argument("results", nargs="+", help="results.json files")
    p.add_argument("--out", default=None, help="write the markdown here")
    p.add_argument("--readme", default=None, help="also update the results block of this README")
    p.add_argument("--bench", default=None, help="a `gpi bench latency --json` file to include")
    p.add_argument(
        "--compare", default=None, help="a `gpi bench compare --json` file (docs and README)"
    )
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("bench", help="benchmarks: policy latency and memory per search backend")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    b = bsub.add_parser("latency", help="per-step latency p50/p99, batch sizes, demo-set sizes")
    b.add_argument("--json", default=None, help="write the rows here")
    b.add_argument("--large", action="store_true", help="add a 10M-state demo set")
    b.add_argument("--calls", type=int, default=200, help="timed calls per row (default 200)")
    b.set_defaults(func=_cmd_bench)
    b = bsub.add_parser(
        "engine",
        help="first act in a fresh process (kernel cache), steady-state act/search, batch 1024",
    )
    b.add_argument("--json", default=None, help="write the rows here")
    b.add_argument(
        "--src", nargs="*", default=[], help="also measure these source trees (e.g. an older src/)"
    )
    b.set_defaults(func=_cmd_bench_engine)
    c = bsub.add_parser(
        "compare", help="GPI, kNN and Diffusion Policy side by side (latency, memory, score)"
    )
    c.add_argument("--json", default=None, help="write the rows and ratios here")
    c.add_argument(
        "--episodes", type=int, default=None, help="score on the first N dp seeds (else: files)"
    )
    c.add_argument("--dp-checkpoint", default=None, help="the small DP (`gpi baseline train dp`)")
    c.add_argument("--calls", type=int, default=200, help="timed GPI / kNN calls (default 200)")
    c.add_argument("--dp-calls", type=int, default=10, help="timed DDIM-10 plans (DDPM: a quarter)")
    c.set_defaults(func=_cmd_bench_compare)

    p = sub.add_parser("version", help="print the gpi version")
    p.set_defaults(func=_cmd_version)
    return parser


def _join_seed_values(argv: list[str]) -> list[str]:
    """`--seeds -5:-3` → `--seeds=-5:-3`: argparse takes a value that starts with '-'
    for an option; joined, the value reaches the seed parser, which names the problem."""
    out = []
    for i, tok in enumerate(argv):
        if i and argv[i - 1] == "--seeds" and tok.startswith("-") and ":" in tok:
            out[-1] = f"--seeds={tok}"
            continue
        out.append(tok)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_join_seed_values(sys.argv[1:] if argv is None else list(argv)))
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, ConnectionError) as exc:
        print(f"gpi {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
