"""`gpi eval TASK`: every task through the one harness (gpi.eval.harness); `gpi viz
TASK`: the same options, one episode recorded for Rerun (gpi.eval.viz)."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from gpi.cli.common import (
    add_executor_arguments,
    add_extra_demos_argument,
    add_gpi_options,
    add_policy_options,
    add_seed_arguments,
    at_least_one,
    check_out,
    data_path,
    executor_options,
    extra_demos_spec,
    policy_file_overrides,
    pusht_config,
    pusht_demos,
    pusht_preset,
    require,
    seed_options,
)
from gpi.data.pusht import PUSHT_DEMOS
from gpi.declared import load_declared
from gpi.eval.gym_env import env_protocols
from gpi.eval.harness import evaluate, format_summary, record_episodes
from gpi.eval.protocols import resolve_seeds
from gpi.eval.viz import RECORDING_SUFFIX, plot_recording, select_episodes
from gpi.io import atomic_copy, write_json
from gpi.tasks.adroit import AdroitConfig
from gpi.tasks.aloha.policy import ALOHA_FRAMES, AlohaConfig
from gpi.tasks.aloha.protocols import ALOHA_PROTOCOLS
from gpi.tasks.maze import default_maze_demos, default_maze_demos_path, draw_maze
from gpi.tasks.pusht.protocols import DEMO_SEEDS, PUSHT_PROTOCOLS
from gpi.tasks.robomimic.policy import ArmConfig
from gpi.tasks.robomimic.protocols import ROBOMIMIC_PROTOCOLS

# Adroit evaluation seeds start far above any generation seed (generation uses
# 0, 1, … by default: 5,000 episodes take about 6,000 seeds).
ADROIT_EVAL_SEED = 1_000_000


def _parser_eval_adroit(esub) -> None:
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
    a.add_argument("--out", default=None, help="results.json")
    a.add_argument("--video", default=None, help="folder for mp4s of the first two episodes")
    add_executor_arguments(a, "1 locally, the CPUs with ray")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.set_defaults(func=_cmd_eval_adroit)


def _cmd_eval_adroit(args: argparse.Namespace) -> int:
    require("eval adroit", ("gymnasium_robotics", "mujoco"), "adroit")
    check_out(args.out)
    run_on = executor_options(args, workers=1)  # one MuJoCo env: cheap beside the build
    seeds = seed_options(args, first=ADROIT_EVAL_SEED, episodes=100)
    spec = _demo_task_spec(args, AdroitConfig)
    return _evaluate_and_write("adroit", spec, seeds, args, run_on, max_steps=200, n_videos=2)


def _demo_task_spec(args: argparse.Namespace, config_cls) -> dict:
    """The runner spec of a task whose policy is fitted on demos (Adroit, robomimic):
    the config fields given on the command line change the task's preset."""
    fields = {k: getattr(args, k, None) for k in config_cls().flat()}
    return {
        "task": args.task,
        "policy": args.policy,
        "demos": args.demos,
        "n_demos": args.n_demos,
        "config": {k: v for k, v in fields.items() if v is not None},
        "render": args.video is not None,
        "progress": not args.quiet,  # while the default demos are generated (once)
    }


def _evaluate_and_write(task, spec, seeds, args, run_on, n_videos, **kw) -> int:
    """Run a task's episodes, print the summary, write --out and list the videos."""
    artifacts: list = []
    r = _evaluate(task, spec, seeds, args, video_dir=args.video, n_videos=n_videos,
                  progress=not args.quiet, artifacts=artifacts, **kw, **run_on)  # fmt: skip
    if r is None:  # `gpi viz`: one episode recorded
        return 0
    print(format_summary(r))
    if args.out:
        write_json(args.out, r)
    for path in (args.out, *(a["_video"] for a in artifacts if "_video" in a)):
        if path:
            print(path)
    _record_after(task, spec, r, args)
    return 0


def add_vector_run_arguments(e: argparse.ArgumentParser) -> None:
    """--out, --video, the executor's options and --envs (a vector env per worker)."""
    e.add_argument("--out", default=None, help="write results.json here")
    e.add_argument("--video", default=None, help="write one mp4 per episode into this folder")
    add_executor_arguments(e, "cores")
    e.add_argument(
        "--envs",
        type=at_least_one,
        default=1,
        help="envs per worker stepped together, one batched policy call per step (default 1)",
    )


def add_viz_arguments(p: argparse.ArgumentParser) -> None:
    """`--viz DIR [--viz-episodes N]`, on every `gpi eval TASK`."""
    p.add_argument(
        "--viz",
        default=None,
        metavar="DIR",
        help="after the evaluation, replay some episodes into Rerun recordings (.rrd) in DIR: "
        "by default up to three failures and the first success (needs the viz extra)",
    )
    p.add_argument(
        "--viz-episodes",
        type=at_least_one,
        default=None,
        metavar="N",
        help="with --viz: record the first N episodes instead",
    )


def _evaluate(task: str, spec: dict, seeds, args, **kw) -> dict | None:
    """`evaluate`, or under `gpi viz` one episode (the first seed, policy seed 0)
    recorded to --out instead (None returned)."""
    if getattr(args, "viz_file", None):
        out = Path(args.viz_file)
        with tempfile.TemporaryDirectory(dir=out.parent if out.parent.is_dir() else None) as tmp:
            (path,) = record_episodes(task, spec, [(seeds[0], 0)], tmp, kw.get("max_steps"))
            atomic_copy(path, out)
        print(out)
        if args.plot:
            print(plot_recording(out, args.plot))
        return None
    if args.viz:
        check_out(args.viz, "--viz", folder=True)
    return evaluate(task, spec, seeds, **kw)


def _record_after(task: str, spec: dict, result: dict, args) -> None:
    """--viz: the chosen episodes of `result` replayed into recordings (listed)."""
    if not args.viz:
        return
    chosen = select_episodes(result["per_episode"], args.viz_episodes)
    for path in record_episodes(task, spec, chosen, args.viz, result["max_steps"]):
        print(path)


def _parser_eval_robomimic(esub) -> None:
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
        help="robomimic HDF5 (generated or downloaded); default: 300 scripted demos, "
        "generated on first use under $GPI_DATA_DIR/robomimic",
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
    r.add_argument("--checkpoint", default=None, help="dp: the checkpoint folder")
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
        choices=["world", "object"],
        help="position pull toward κ's eef (world), or κ's pose relative to the object "
        "while κ approaches it, the object itself once held (object; gpi.frames)",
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
    r.add_argument("--out", default=None, help="results.json")
    r.add_argument("--video", default=None, help="folder for an mp4 of the first episode")
    add_executor_arguments(r, "1 locally, the CPUs with ray")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_eval_robomimic)


def _cmd_eval_robomimic(args: argparse.Namespace) -> int:
    require("eval robomimic", ("robosuite", "h5py", "mujoco"), "robomimic")

    check_out(args.out)
    run_on = executor_options(args, workers=1)  # one MuJoCo env per worker
    protocol, seeds, _, max_steps = resolve_seeds(
        ROBOMIMIC_PROTOCOLS, args.protocol, args.seeds, args.seed, args.episodes
    )
    spec = _demo_task_spec(args, ArmConfig)
    if args.policy == "dp":
        require("eval robomimic --policy dp", ("torch", "diffusers"), "baselines")
        if not args.checkpoint:
            raise ValueError("--policy dp: --checkpoint DIR (from `gpi baseline train dp`)")
        spec.update(checkpoint=args.checkpoint, sampler=args.sampler)
    return _evaluate_and_write("robomimic", spec, seeds, args, run_on, n_videos=1,
                               max_steps=max_steps, protocol=protocol)  # fmt: skip


def _parser_eval_aloha(esub) -> None:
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
    r.add_argument("--demos", default=None,
                   help="state and pixels/segment: ALOHA episode folder (`gpi data generate "
                   "aloha`)")  # fmt: skip
    r.add_argument("--encoder", default=None, choices=["segment", "action"],
                   help="pixels: segment (the objects' poses from the top camera by colour, "
                   "no learned model, then the state policy; default) or action (the "
                   "paper's action CNN, --checkpoint)")  # fmt: skip
    r.add_argument("--checkpoint", default=None,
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
    r.add_argument("--out", default=None, help="results.json")
    r.add_argument("--video", default=None, help="folder for an mp4 of the first episode")
    add_executor_arguments(r, "1 locally, the CPUs with ray")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_eval_aloha)


def _cmd_eval_aloha(args: argparse.Namespace) -> int:
    require("eval aloha", ("gym_aloha", "dm_control", "h5py"), "aloha")

    check_out(args.out)
    encoder = args.encoder or ("segment" if args.obs == "pixels" else None)
    if args.obs == "state" and (args.encoder or args.checkpoint):
        raise ValueError("--encoder, --checkpoint: only with --obs pixels")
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
    spec = {**_demo_task_spec(args, AlohaConfig), "obs": args.obs, "encoder": encoder,
            "checkpoint": args.checkpoint}  # fmt: skip
    return _evaluate_and_write("aloha", spec, seeds, args, run_on, n_videos=1,
                               max_steps=max_steps, protocol=protocol)  # fmt: skip


def _parser_eval_maze(esub) -> None:
    """`gpi eval maze`"""
    m = esub.add_parser("maze", help="2D PointMaze: plan a demo suffix, follow it with GPI")
    m.add_argument("--maze", required=True, choices=["umaze", "medium", "large"])
    add_seed_arguments(m, "A:B, pair seeds A..B-1", "pairs (default 100)")
    m.add_argument("--demos", default=None, help="from `gpi data generate maze` (default: cached)")
    m.add_argument("--paper-scale", action="store_true", help="default demos of 1M steps")
    m.add_argument("--perturb", action="store_true", help="kick the agent a third of the way")
    m.add_argument(
        "--follow", default="gpi", choices=["gpi", "replay"], help="closed loop or open-loop replay"
    )
    m.add_argument("--out", default=None, help="results.json")
    m.add_argument(
        "--video", default=None, help="folder for the figure and mp4s of the first four pairs"
    )
    add_executor_arguments(m, "1 locally, the CPUs with ray")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=_cmd_eval_maze)


def _cmd_eval_maze(args: argparse.Namespace) -> int:
    require("eval maze", ("gymnasium_robotics", "mujoco"), "maze")
    check_out(args.out)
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
    r = _evaluate(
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
    _record_after("maze", spec, r, args)
    return 0


def _parser_eval(esub) -> None:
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
        choices=["dp", "paper", "tune", "heldout", "lerobot"],
        help="named protocol (default dp; lerobot: lerobot-eval's seeds 1000..1049 and its "
        "reset, gym-pusht's reset(seed=s))",
    )
    add_seed_arguments(e, "A:B, env seeds A..B-1", "number of episodes (with --seed)")
    e.add_argument(
        "--policy-seeds", type=at_least_one, default=None, help="policy seeds per env seed"
    )
    e.add_argument("--max-steps", type=at_least_one, default=None, help="override the step limit")
    e.add_argument("--policy-file", default=None, help="evaluate a policy saved by `gpi fit`")
    e.add_argument(
        "--data",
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
    check_out(args.out)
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
    spec["reset"] = PUSHT_PROTOCOLS[args.protocol or "dp"].reset
    spec.update(extra_demos_spec(args))
    if args.policy == "dp":
        spec["checkpoint"], spec["sampler"] = args.checkpoint, args.sampler
    if args.obs == "pixels":
        spec["encoder"] = args.encoder
        spec["checkpoint"] = args.checkpoint
    result = _evaluate(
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
    _record_after("pusht", spec, result, args)
    return 0


def _parser_eval_env(esub) -> None:
    """`gpi eval env:ENV_ID` (the command line's `env:ID` reaches this parser as
    `env --env-id ID`: `split_env_task`)"""
    e = esub.add_parser(
        "env",
        help="env:ENV_ID — any Gymnasium env, with a policy file of a declared task "
        "(`gpi fit --data D --spec S.toml`)",
        description="`gpi eval env:ENV_ID --policy-file F`: the declaration inside F maps the "
        "env's observations to the state and the policy's output to env actions; the "
        "protocols are those of the task registered for the env (PushT's for "
        "gym_pusht/PushT-v0), else --seeds.",
    )
    e.add_argument("--env-id", default=None, help=argparse.SUPPRESS)
    e.add_argument("--policy-file", required=True, help="from `gpi fit --data D --spec S`")
    e.add_argument("--protocol", default=None, help="a protocol of the env's task (its first)")
    add_seed_arguments(e, "A:B, env seeds A..B-1", "number of episodes (with --seed)")
    e.add_argument(
        "--policy-seeds", type=at_least_one, default=None, help="policy seeds per env seed"
    )
    e.add_argument("--max-steps", type=at_least_one, default=None, help="override the step limit")
    add_vector_run_arguments(e)
    e.add_argument(
        "--io-dtype", default="float64", choices=["float64", "float32"],
        help="float32: observations and actions pass through float32, as LeRobot's "
        "tensors carry them (lerobot-eval's episodes, reproduced)",
    )  # fmt: skip
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_cmd_eval_env)


def _cmd_eval_env(args: argparse.Namespace) -> int:
    require("eval env", ("gymnasium",), "pusht")
    check_out(args.out)
    _, decl, _ = load_declared(args.policy_file)
    env_id = args.env_id or decl.env.id
    if not env_id:
        raise ValueError("env: give env:ENV_ID (the declaration names no env.id)")
    protocols = env_protocols(env_id, decl.env.protocols)
    protocol, seeds, policy_seeds, max_steps = resolve_seeds(
        protocols, args.protocol, args.seeds, args.seed, args.episodes, args.policy_seeds
    )
    if decl.env.max_steps is not None:
        max_steps = decl.env.max_steps
    spec = {"policy_file": args.policy_file, "env_id": env_id,
            "reset": protocols[args.protocol or next(iter(protocols))].reset,
            "protocols": decl.env.protocols,
            # frames only for videos and recordings (robosuite renders with every step)
            "render": bool(args.video or args.viz or getattr(args, "viz_file", None)),
            "io_dtype": args.io_dtype}  # fmt: skip
    run_on = executor_options(args)
    return _evaluate_and_write(
        "env", spec, seeds, args, run_on, n_videos=None, protocol=protocol,
        policy_seeds=policy_seeds, envs=args.envs,
        max_steps=max_steps if args.max_steps is None else args.max_steps,
    )  # fmt: skip


def split_env_task(argv: list[str]) -> list[str]:
    """`eval env:ID …` / `viz env:ID …` → `eval env --env-id ID …` (argparse's task
    names are fixed words; an env id is the user's)."""
    out = list(argv)
    for i, tok in enumerate(out[:-1]):
        if tok in ("eval", "viz") and out[i + 1].startswith("env:"):
            env_id = out[i + 1][len("env:") :]
            if not env_id:
                raise SystemExit("gpi: env: expected env:ENV_ID (e.g. env:gym_pusht/PushT-v0)")
            out[i + 1 : i + 2] = ["env", "--env-id", env_id]
            break
    return out


TASK_PARSERS = (_parser_eval_env, _parser_eval,
                _parser_eval_maze, _parser_eval_adroit, _parser_eval_robomimic,
                _parser_eval_aloha)  # fmt: skip


def add_parsers(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a policy on a benchmark protocol → results.json")
    esub = p.add_subparsers(dest="task", metavar="TASK", required=True)
    for build in TASK_PARSERS:
        build(esub)
    for task in esub.choices.values():
        add_viz_arguments(task)
    v = sub.add_parser(
        "viz",
        help="record one episode for Rerun (.rrd): the eval options, --seed S, --out FILE.rrd",
    )
    vsub = v.add_subparsers(dest="task", metavar="TASK", required=True)
    for build in TASK_PARSERS:
        build(vsub)
    for task in vsub.choices.values():
        task.add_argument("--plot", default=None, metavar="FILE.png",
                          help="also draw the recording's weights, distances, dominant demo "
                          "and flows over the steps")  # fmt: skip
        task.set_defaults(eval_func=task.get_default("func"), func=_cmd_viz, viz=None,
                          viz_episodes=None)  # fmt: skip


def _cmd_viz(args: argparse.Namespace) -> int:
    """`gpi viz TASK --seed S … --out FILE.rrd`: the eval command, one episode recorded."""
    if not args.out or not str(args.out).endswith(RECORDING_SUFFIX):
        raise ValueError(f"--out: a recording FILE.rrd, got {args.out!r}")
    if getattr(args, "seed", None) is None:
        raise ValueError("--seed S: the episode to record")
    check_out(args.out)
    check_out(args.plot, "--plot")
    args.episodes = args.episodes or 1
    args.viz_file, args.out = args.out, None
    return args.eval_func(args)
