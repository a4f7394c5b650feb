"""`gpi bench` and `gpi report`: benchmarks, and results files into tables."""

from __future__ import annotations

import argparse

from gpi.bench.aloha import run_aloha_pixel_bench
from gpi.bench.aloha_segment import format_segment_rows, run_segment_bench
from gpi.bench.compare import run_compare
from gpi.bench.engine import run_engine_bench
from gpi.bench.executors import run_executor_bench
from gpi.bench.latency import run_latency_bench
from gpi.bench.robomimic import run_robomimic_bench
from gpi.cli.common import (
    add_extra_demos_argument,
    at_least_one,
    extra_demos,
    require,
)
from gpi.cli.paths import input_path, output_path
from gpi.eval.protocols import parse_seed_range
from gpi.eval.report import check_results_file, format_compare, write_report
from gpi.io import write_json
from gpi.tasks.aloha.runner import default_encoder
from gpi.tasks.robomimic.runner import default_demos_path


def _cmd_bench_engine(args: argparse.Namespace) -> int:
    result = run_engine_bench([None, *args.src])
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _cmd_bench_executors(args: argparse.Namespace) -> int:
    require("bench executors", ("ray", "gym_pusht"), "ray")

    result = run_executor_bench(points=args.points, episodes=args.episodes)
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    result = run_latency_bench(
        large=args.large,
        calls=args.calls,
        extra_demos=extra_demos(args.extra_demos, args.extra_episodes),
        extra_episodes=args.extra_episodes,
        synthetic=not args.no_synthetic,
        backends=args.backends,
    )
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _cmd_bench_robomimic(args: argparse.Namespace) -> int:
    require("bench robomimic", ("h5py",), "robomimic")

    files = {}
    for spec in args.demos or ["lift", "can", "square"]:
        task, _, path = spec.partition("=")
        files[task] = path or str(default_demos_path(task))
    result = run_robomimic_bench(files, calls=args.calls)
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _task_paths(flag: str, specs: list[str]) -> dict[str, str]:
    """TASK=PATH arguments as {task: path}, a bad one named."""
    out = {}
    for spec in specs:
        task, sep, path = spec.partition("=")
        if not sep or not task or not path:
            raise ValueError(f"{flag}: expected TASK=PATH, got {spec!r}")
        out[task] = path
    return out


def _cmd_bench_aloha(args: argparse.Namespace) -> int:
    require("bench aloha", ("torch", "safetensors", "h5py"), "vision")

    data = _task_paths("--data", args.data)
    checkpoints = _task_paths("--encoder", args.encoder or [])
    for task in data:
        checkpoints.setdefault(task, str(default_encoder(task)))
    if set(checkpoints) != set(data):
        raise ValueError(f"--data: give an image dataset for each task {sorted(checkpoints)}")
    result = run_aloha_pixel_bench(checkpoints, data, calls=args.calls)
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _cmd_bench_aloha_segment(args: argparse.Namespace) -> int:
    require("bench aloha-segment", ("gym_aloha", "dm_control", "h5py"), "aloha")
    result = run_segment_bench(args.task, args.demos, parse_seed_range(args.seeds),
                               n_frames=args.frames, n_demos=args.n_demos)  # fmt: skip
    print(format_segment_rows(result))
    if args.json:
        write_json(args.json, result)
        print(args.json)
    return 0


def _cmd_bench_compare(args: argparse.Namespace) -> int:
    require("bench compare", ("torch", "diffusers"), "baselines")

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
    for path in args.results:  # every file checked before anything is written
        check_results_file(path)
    text = write_report(
        args.results,
        out=args.out,
        readme=args.readme,
        bench=args.bench,
        compare=args.compare,
        lerobot=args.lerobot,
        executors=args.executors,
        pages=args.pages,
    )
    print(text)
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("report", help="results.json files → markdown table (docs/results.md)")
    p.add_argument("results", nargs="+", action=input_path("file"), help="results.json files")
    p.add_argument("--out", default=None, action=output_path(), help="write the markdown here")
    p.add_argument(
        "--readme",
        default=None,
        action=output_path("inplace"),
        help="also fill the generated blocks of this README",
    )
    p.add_argument(
        "--pages",
        action=output_path("inplace"),
        nargs="+",
        default=[],
        help="documentation pages whose generated blocks (<!-- report:NAME … -->) to fill",
    )
    p.add_argument(
        "--executors",
        default=None,
        help="a `gpi bench executors --json` file to include",
        action=input_path("file"),
    )
    p.add_argument(
        "--bench",
        default=None,
        action=input_path("file"),
        help="a `gpi bench latency --json` file to include",
    )
    p.add_argument(
        "--compare",
        default=None,
        help="a `gpi bench compare --json` file (docs and README)",
        action=input_path("file"),
    )
    p.add_argument(
        "--lerobot",
        default=None,
        help="`make lerobot-check`'s results/lerobot_check.json",
        action=input_path("file"),
    )
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("bench", help="benchmarks: policy latency and memory per search backend")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    b = bsub.add_parser("latency", help="per-step latency p50/p99, batch sizes, demo-set sizes")
    b.add_argument("--json", default=None, action=output_path(), help="write the rows here")
    b.add_argument("--large", action="store_true", help="add a 10M-state demo set")
    b.add_argument("--calls", type=int, default=200, help="timed calls per row (default 200)")
    add_extra_demos_argument(b)
    b.add_argument(
        "--no-synthetic", action="store_true", help="leave out the synthetic 250k and 1M sets"
    )
    b.add_argument(
        "--backends", nargs="+", default=None, help="only these (numpy tree ann brute blocks)"
    )
    b.set_defaults(func=_cmd_bench)
    b = bsub.add_parser(
        "engine",
        help="first act in a fresh process (kernel cache), steady-state act/search, batch 1024",
    )
    b.add_argument("--json", default=None, action=output_path(), help="write the rows here")
    b.add_argument(
        "--src",
        nargs="*",
        default=[],
        help="also measure these source trees (e.g. an older src/)",
        action=input_path("folder"),
    )
    b.set_defaults(func=_cmd_bench_engine)
    b = bsub.add_parser(
        "executors",
        help="one study on the local pool and on Ray, 1 and 2 workers: wall, speed-up, overhead",
    )
    b.add_argument("--points", type=at_least_one, default=20, help="study points (default 20)")
    b.add_argument("--episodes", type=at_least_one, default=50, help="per point (default 50)")
    b.add_argument("--json", default=None, action=output_path(), help="write the rows here")
    b.set_defaults(func=_cmd_bench_executors)
    r = bsub.add_parser(
        "robomimic", help="arm policies: act latency p50/p99 and memory at 50/100/300 demos"
    )
    r.add_argument(
        "--demos", nargs="+", default=None, metavar="TASK=FILE",
        action=input_path(keyed=True),
        help="task=robomimic HDF5 per task (default: the scripted sets under $GPI_DATA_DIR)",
    )  # fmt: skip
    r.add_argument("--calls", type=at_least_one, default=500, help="timed calls per row")
    r.add_argument("--json", default=None, action=output_path(), help="write the rows here")
    r.set_defaults(func=_cmd_bench_robomimic)
    a = bsub.add_parser(
        "aloha", help="ALOHA pixel policy: act latency p50/p99 (CNN + GPI) and memory"
    )
    a.add_argument(
        "--data", nargs="+", required=True, metavar="TASK=FOLDER",
        action=input_path(keyed=True),
        help="the image dataset per task (`gpi data generate aloha`): its validation frames",
    )  # fmt: skip
    a.add_argument(
        "--encoder", nargs="+", default=None, metavar="TASK=FOLDER",
        action=input_path(keyed=True),
        help="action-CNN checkpoint per task (default: the shipped ones)",
    )  # fmt: skip
    a.add_argument("--calls", type=at_least_one, default=400, help="timed calls per task")
    a.add_argument("--json", default=None, action=output_path(), help="write the rows here")
    a.set_defaults(func=_cmd_bench_aloha)
    g = bsub.add_parser(
        "aloha-segment",
        help="ALOHA segment encoder: pose error on held-out frames, pixel-step latency, memory",
    )
    g.add_argument("--task", required=True, choices=["transfer-cube", "insertion"])
    g.add_argument(
        "--demos",
        required=True,
        action=input_path(),
        help="ALOHA episode folder (the state policy's)",
    )
    g.add_argument("--n-demos", type=at_least_one, default=50, help="the first N demos")
    g.add_argument("--seeds", default="200000:200050", help="A:B episode seeds (heldout)")
    g.add_argument("--frames", type=at_least_one, default=200, help="scored frames")
    g.add_argument("--json", default=None, action=output_path(), help="write the result here")
    g.set_defaults(func=_cmd_bench_aloha_segment)
    c = bsub.add_parser(
        "compare", help="GPI, kNN and Diffusion Policy side by side (latency, memory, score)"
    )
    c.add_argument(
        "--json", default=None, action=output_path(), help="write the rows and ratios here"
    )
    c.add_argument(
        "--episodes", type=int, default=None, help="score on the first N dp seeds (else: files)"
    )
    c.add_argument(
        "--dp-checkpoint",
        default=None,
        action=input_path(),
        help="the small DP (`gpi baseline train dp`)",
    )
    c.add_argument("--calls", type=int, default=200, help="timed GPI / kNN calls (default 200)")
    c.add_argument("--dp-calls", type=int, default=10, help="timed DDIM-10 plans (DDPM: a quarter)")
    c.set_defaults(func=_cmd_bench_compare)
