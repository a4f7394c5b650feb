"""`gpi data`: download and verify datasets, generate demonstrations."""

from __future__ import annotations

import argparse

from gpi.cli.common import (
    add_executor_arguments,
    add_extra_demos_argument,
    add_policy_options,
    data_path,
    executor_options,
    extra_demos_spec,
    pusht_config,
    pusht_preset,
    require,
)
from gpi.cli.paths import PUSHT_DATA_ALIASES, input_path, output_path
from gpi.data.convert import TARGETS, convert_demos
from gpi.data.pusht import download_pusht
from gpi.data.registry import format_names
from gpi.data.robomimic import download_robomimic
from gpi.eval.protocols import GENERATION_SEEDS, parse_seed_range
from gpi.io import write_json
from gpi.tasks.adroit import generate_adroit_demos, save_adroit_demos
from gpi.tasks.aloha.generate import generate_aloha_demos
from gpi.tasks.maze import generate_maze_demos, maze_demos_to_minari, save_maze_demos
from gpi.tasks.pusht.generate import generate_pusht_demos
from gpi.tasks.robomimic.generate import (
    DEFAULT_DEMOS,
    default_demos_text,
    generate_robomimic_demos,
    replay_robomimic,
)


def _parser_download(dsub) -> None:
    """`gpi data download DATASET`"""
    d = dsub.add_parser("download", help="download, verify and install a dataset")
    d.add_argument("dataset", choices=["pusht", "robomimic"], help="which dataset")
    d.add_argument(
        "--task", default=None, choices=["lift", "can", "square"], help="robomimic: the task"
    )
    d.add_argument(
        "--kind",
        default="ph",
        choices=["ph", "mh"],
        help="robomimic: proficient-human (ph, 200 demos) or multi-human (mh, 300)",
    )
    d.add_argument(
        "--dest",
        default=None,
        help="data folder (default: $GPI_DATA_DIR or ~/.cache/gpi)",
        action=output_path("folder"),
    )
    d.add_argument(
        "--source",
        action=input_path(),
        default=None,
        help="pusht: URL, pusht.zip, a folder holding the .zarr, or the .zarr itself "
        "(default: Diffusion Policy's published pusht.zip); robomimic: URL or a local "
        "low_dim_v15.hdf5 (default: robomimic's v1.5 file on its dataset repository)",
    )
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_cmd_download)


def _cmd_download(args: argparse.Namespace) -> int:
    if args.dataset == "robomimic":
        require("data download robomimic", ("h5py",), "robomimic")

        if args.task is None:
            raise ValueError("data download robomimic: --task lift|can|square")
        path = download_robomimic(
            args.task, args.kind, dest=args.dest, source=args.source, quiet=args.quiet
        )
    else:
        if args.task is not None:
            raise ValueError("--task: only for robomimic")
        path = download_pusht(dest=args.dest, source=args.source, quiet=args.quiet)
    print(path)
    return 0


def _parser_generate_maze(gsub) -> None:
    """`gpi data generate maze`"""
    g = gsub.add_parser("maze", help="PointMaze legs from D4RL's waypoint demonstrator")
    g.add_argument("--maze", required=True, choices=["umaze", "medium", "large"])
    g.add_argument("--episodes", type=int, default=None, help="number of demonstration legs")
    g.add_argument("--steps", type=int, default=None, help="or: total steps (D4RL: 1000000)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--action-noise", type=float, default=0.0, help="σ of Gaussian action noise")
    g.add_argument("--out", required=True, help="demonstration file (.npz)", action=output_path())
    g.add_argument(
        "--minari", default=None, help="also write a Minari dataset with this id (needs minari)"
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate_maze)


def _cmd_generate_maze(args: argparse.Namespace) -> int:
    require("data generate maze", ("gymnasium_robotics", "mujoco"), "maze")

    demos = generate_maze_demos(
        args.maze,
        n_episodes=args.episodes,
        n_steps=args.steps,
        seed=args.seed,
        action_noise=args.action_noise,
        progress=not args.quiet,
    )
    save_maze_demos(demos, args.out)
    print(f"{demos.n_episodes} demos, {demos.n_steps} steps: {args.out}")
    if args.minari:
        dataset = maze_demos_to_minari(demos, args.minari)
        print(f"minari dataset {args.minari}: {dataset.total_episodes} episodes")
    return 0


def _parser_generate_pusht(gsub) -> None:
    """`gpi data generate pusht`"""
    g = gsub.add_parser(
        "pusht",
        help="PushT rollouts of a policy (GPI, kNN, DP) on reserved seeds, kept on success",
    )
    first = GENERATION_SEEDS["pusht"].start
    g.add_argument(
        "--seeds",
        required=True,
        help=f"A:B, env seeds A..B-1, within the reserved {first}.. (protocols.md)",
    )
    g.add_argument("--policy", default="gpi", choices=["gpi", "knn", "dp"])
    g.add_argument(
        "--checkpoint", default=None, action=input_path(), help="dp: the checkpoint folder"
    )
    g.add_argument("--sampler", default=None, choices=["ddim10", "ddpm100"],
                   help="dp: the sampler (default ddim10)")  # fmt: skip
    g.add_argument(
        "--keep-success",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="keep only successful episodes, each ending at its first success (default)",
    )
    g.add_argument("--images", action="store_true", help="also the env's 96x96 render per step")
    g.add_argument(
        "--near-goal-steps",
        type=int,
        default=None,
        metavar="N",
        help="cut an episode that took more than N steps from its first state near the goal "
        "(reward >= 0.9) to success after that state, so no demo shows the block circled "
        "near the goal (default: keep every step)",
    )
    g.add_argument(
        "--data",
        default=None,
        action=input_path(aliases=PUSHT_DATA_ALIASES),
        help="the policy's demos: embedded, cache, a .zarr",
    )
    add_extra_demos_argument(g)
    g.add_argument(
        "--out",
        required=True,
        help="replay buffer to write (.zarr folder; an existing one is replaced whole)",
        action=output_path("replaced"),
    )
    add_executor_arguments(g, "cores")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    add_policy_options(g)
    g.set_defaults(func=_cmd_generate_pusht)


def _cmd_generate_pusht(args: argparse.Namespace) -> int:
    require("data generate pusht", ("gymnasium", "gym_pusht", "pymunk", "zarr"), "pusht")
    if args.policy == "dp":
        require("data generate pusht --policy dp", ("torch", "diffusers"), "baselines")
        if not args.checkpoint:
            raise ValueError("--policy dp: --checkpoint DIR (from `gpi baseline train dp`)")

    if args.policy != "dp" and (args.sampler is not None or args.checkpoint is not None):
        raise ValueError("--sampler, --checkpoint: only with --policy dp")
    seeds = parse_seed_range(args.seeds)
    run_on = executor_options(args)
    spec = {
        "config": pusht_config(args).to_dict(),
        "data": data_path(args.data),
        "policy": args.policy,
        **extra_demos_spec(args),
    }
    if args.policy == "dp":
        spec["checkpoint"], spec["sampler"] = args.checkpoint, args.sampler or "ddim10"
    info = generate_pusht_demos(
        args.out,
        spec,
        seeds,
        keep_success=args.keep_success,
        images=args.images,
        progress=not args.quiet,
        preset=pusht_preset(args),
        near_goal_steps=args.near_goal_steps,
        **run_on,
    )
    cut = ""
    if args.near_goal_steps is not None:
        cut = f", {len(info['episode_seeds_cut'])} cut near the goal"
    print(
        f"{info['episodes_kept']} episodes kept of {info['episodes_run']} run "
        f"({info['episodes_successful']} successful{cut}): {args.out}"
    )
    return 0


def _parser_generate_adroit(gsub) -> None:
    """`gpi data generate adroit`"""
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
    g.add_argument("--out", required=True, help="demonstration file (.npz)", action=output_path())
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate_adroit)


def _cmd_generate_adroit(args: argparse.Namespace) -> int:
    require("data generate adroit", ("gymnasium_robotics", "mujoco"), "adroit")

    demos = generate_adroit_demos(
        args.task,
        args.episodes,
        seed=args.seed,
        noise=args.noise,
        keep_failed=args.keep_failed,
        progress=not args.quiet,
    )
    save_adroit_demos(demos, args.out)
    print(
        f"{demos.n_episodes} episodes ({int(demos.info['success'].sum())} successful, "
        f"{demos.info['attempts']} run), {demos.n_steps} steps: {args.out}"
    )
    return 0


def _parser_generate_aloha(gsub) -> None:
    """`gpi data generate aloha`"""
    g = gsub.add_parser(
        "aloha",
        help="ALOHA sim episodes from scripted end-effector policies, replayed in joint "
        "space (ACT episode files; needs the aloha environment, `make aloha-env`)",
    )
    g.add_argument("--task", required=True, choices=["transfer-cube", "insertion"])
    first = GENERATION_SEEDS["aloha"].start
    g.add_argument(
        "--seeds",
        default=f"{first}:{first + 500}",
        help=f"A:B, episode seeds, within the reserved {first}.. (protocols.md)",
    )
    g.add_argument("--keep", type=int, default=50, help="stop after this many (default 50, ACT's)")
    g.add_argument("--no-images", action="store_true",
                   help="no top-camera frames (a state-only dataset, ~100× faster)")  # fmt: skip
    g.add_argument(
        "--out",
        required=True,
        help="folder for episode_<i>.hdf5 (new or empty)",
        action=output_path("replaced"),
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate_aloha)


def _cmd_generate_aloha(args: argparse.Namespace) -> int:
    require("data generate aloha", ("gym_aloha", "dm_control", "h5py"), "aloha")

    cameras = () if args.no_images else ("top",)
    info = generate_aloha_demos(args.task, args.out, parse_seed_range(args.seeds),
                                n_keep=args.keep, cameras=cameras,
                                progress=not args.quiet)  # fmt: skip
    print(
        f"{info['episodes_kept']} episodes kept of {info['episodes_run']} run "
        f"(replay success {100 * info['replay_success']:.1f}%): {args.out}"
    )
    return 0


def _parser_generate_robomimic(gsub) -> None:
    """`gpi data generate robomimic`"""
    g = gsub.add_parser(
        "robomimic",
        help="Lift / Can / Square episodes from the scripted experts (robomimic HDF5)",
    )
    g.add_argument("--task", required=True, choices=["lift", "can", "square"])
    first = GENERATION_SEEDS["robomimic"].start
    g.add_argument(
        "--seeds",
        default=f"{first}:{first + 2000}",
        help=f"A:B, episode seeds, within the reserved {first}.. (protocols.md)",
    )
    g.add_argument(
        "--keep", type=int, default=None,
        help=f"stop after this many successes (default: the task's, {default_demos_text()})",
    )  # fmt: skip
    g.add_argument(
        "--styles",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="draw speed, heights, grasp offset and action noise per episode (default)",
    )
    g.add_argument(
        "--out", required=True, help="robomimic HDF5 file to write", action=output_path()
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate_robomimic)


def _cmd_generate_robomimic(args: argparse.Namespace) -> int:
    require("data generate robomimic", ("robosuite", "h5py", "mujoco"), "robomimic")

    info = generate_robomimic_demos(
        args.task,
        args.out,
        parse_seed_range(args.seeds),
        n_keep=DEFAULT_DEMOS[args.task] if args.keep is None else args.keep,
        styles=args.styles,
        progress=not args.quiet,
    )
    print(
        f"{info['episodes_kept']} episodes kept of {info['episodes_run']} run "
        f"(expert success {100 * info['expert_success']:.1f}%): {args.out}"
    )
    return 0


def _parser_replay(dsub) -> None:
    """`gpi data replay PATH`"""
    r = dsub.add_parser(
        "replay", help="replay a robomimic file's actions from each stored states[0]"
    )
    r.add_argument("path", action=input_path("file"), help="robomimic HDF5 file")
    r.add_argument("--demos", type=int, default=None, help="only the first N demos")
    r.add_argument(
        "--json", default=None, action=output_path(), help="also write the measurement here"
    )
    r.set_defaults(func=_cmd_replay)


def _cmd_replay(args: argparse.Namespace) -> int:
    require("data replay robomimic", ("robosuite", "h5py", "mujoco"), "robomimic")

    r = replay_robomimic(args.path, n=args.demos)
    print(
        f"{r['demos']} demos replayed from states[0]: {r['replay_success']} succeed; largest "
        f"deviation from the stored next_obs: eef {1000 * r['max_eef_dev_m']:.2f} mm, "
        f"object {1000 * r['max_object_dev_m']:.2f} mm"
    )
    if args.json:
        write_json(args.json, {"path": str(args.path), **r})
    return 0


def _parser_convert(dsub) -> None:
    """`gpi data convert SRC DEST`"""
    c = dsub.add_parser(
        "convert", help="write demonstrations in another format (LeRobot v3.0, Minari, robomimic)"
    )
    c.add_argument(
        "src",
        action=input_path(),
        help="any dataset gpi reads (LeRobot, zarr, robomimic, Minari, npz)",
    )
    c.add_argument(
        "dest",
        action=output_path("new"),
        help="new folder (lerobot, minari: its name is the dataset id, "
        "e.g. pusht-human-v0) or .hdf5 file (robomimic)",
    )
    c.add_argument("--to", required=True, choices=list(TARGETS))
    c.add_argument(
        "--format",
        default="auto",
        choices=format_names(),
        help="the source's format (default: detected)",
    )
    c.add_argument(
        "--state-key",
        dest="state_keys",
        action="append",
        default=None,
        metavar="K",
        help="source state array(s) (default: the format's)",
    )
    c.add_argument("--action-key", default=None, metavar="K")
    c.add_argument(
        "--image-key",
        default=None,
        metavar="K",
        help="source frames to write as the video observation.image (PushT zarr: img)",
    )
    c.add_argument("--max-episodes", type=int, default=None, help="only the first N episodes")
    c.add_argument(
        "--fps", type=int, default=None, help="frame rate (default: the source's, else 10, PushT's)"
    )
    c.add_argument(
        "--task", dest="task_text", default=None, help="lerobot: the episodes' task text"
    )
    c.set_defaults(func=_cmd_convert)


def _cmd_convert(args: argparse.Namespace) -> int:
    out = convert_demos(
        args.src, args.dest, args.to, format=args.format, state_keys=args.state_keys,
        action_key=args.action_key, image_key=args.image_key,
        max_episodes=args.max_episodes, fps=args.fps, task=args.task_text or "",
    )  # fmt: skip
    print(out)
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("data", help="fetch and verify datasets (PushT demonstrations)")
    dsub = p.add_subparsers(dest="data_command", metavar="DATASET", required=True)
    _parser_download(dsub)
    _parser_convert(dsub)
    gen = dsub.add_parser(
        "generate", help="generate demonstrations with a scripted or expert policy"
    )
    gsub = gen.add_subparsers(dest="dataset", metavar="DATASET", required=True)
    _parser_generate_maze(gsub)
    _parser_generate_pusht(gsub)
    _parser_generate_adroit(gsub)
    _parser_generate_robomimic(gsub)
    _parser_generate_aloha(gsub)
    _parser_replay(dsub)
