"""What every `gpi eval TASK` command shares: the run arguments, the evaluation (or,
under `gpi viz`, one episode recorded), the results written and the recordings after.
The tasks' own commands live with the tasks (`gpi.tasks.<task>.cli`, registered in
`gpi.registry`)."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from gpi.cli.common import add_executor_arguments, at_least_one, refuse_inert_flags
from gpi.cli.paths import output_path
from gpi.eval.harness import evaluate, format_summary, record_episodes
from gpi.eval.viz import plot_recording, select_episodes
from gpi.io import atomic_copy, write_json

__all__ = [
    "add_vector_run_arguments",
    "add_viz_arguments",
    "demo_task_spec",
    "evaluate_and_write",
    "evaluate_or_record",
    "record_after",
]


def demo_task_spec(args: argparse.Namespace, presets: dict) -> dict:
    """The runner spec of a task whose policy is fitted on demos (Adroit, robomimic,
    ALOHA): the config fields given on the command line change the task's preset
    (`presets[args.task]`); a flag that preset would ignore is refused, named."""
    preset = presets[args.task]
    fields = {k: getattr(args, k, None) for k in preset.flat()}
    given = {k: v for k, v in fields.items() if v is not None}
    refuse_inert_flags(given, preset.replace(**given).flat())
    return {
        "task": args.task,
        "policy": args.policy,
        "demos": args.demos,
        "n_demos": args.n_demos,
        "config": given,
        "render": args.video is not None,
        "progress": not args.quiet,  # while the default demos are generated (once)
    }


def evaluate_and_write(task, spec, seeds, args, run_on, n_videos, **kw) -> int:
    """Run a task's episodes, print the summary, write --out and list the videos."""
    artifacts: list = []
    r = evaluate_or_record(task, spec, seeds, args, video_dir=args.video, n_videos=n_videos,
                  progress=not args.quiet, artifacts=artifacts, **kw, **run_on)  # fmt: skip
    if r is None:  # `gpi viz`: one episode recorded
        return 0
    print(format_summary(r))
    if args.out:
        write_json(args.out, r)
    for path in (args.out, *(a["_video"] for a in artifacts if "_video" in a)):
        if path:
            print(path)
    record_after(task, spec, r, args)
    return 0


def add_vector_run_arguments(e: argparse.ArgumentParser) -> None:
    """--out, --video, the executor's options, --envs (a vector env per worker) and
    --io-dtype (observations and actions through float32, as LeRobot carries them)."""
    e.add_argument("--out", default=None, action=output_path(), help="write results.json here")
    e.add_argument(
        "--video",
        default=None,
        action=output_path("folder"),
        help="write one mp4 per episode into this folder",
    )
    add_executor_arguments(e, "cores")
    e.add_argument(
        "--envs",
        type=at_least_one,
        default=1,
        help="envs per worker stepped together, one batched policy call per step (default 1)",
    )
    e.add_argument(
        "--io-dtype", default="float64", choices=["float64", "float32"],
        help="float32: observations and actions pass through float32, as LeRobot's "
        "tensors carry them (lerobot-eval's episodes, reproduced)",
    )  # fmt: skip


def add_viz_arguments(p: argparse.ArgumentParser) -> None:
    """`--viz DIR [--viz-episodes N]`, on every `gpi eval TASK`."""
    p.add_argument(
        "--viz",
        action=output_path("folder"),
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


def evaluate_or_record(task: str, spec: dict, seeds, args, **kw) -> dict | None:
    """`evaluate`, or under `gpi viz` one episode (the first seed, policy seed 0)
    recorded to --out instead (None returned)."""
    if getattr(args, "viz_episodes", None) is not None and not args.viz:
        raise ValueError("--viz-episodes: only with --viz DIR (the recordings' folder)")
    if getattr(args, "viz_file", None):
        out = Path(args.viz_file)
        with tempfile.TemporaryDirectory(dir=out.parent if out.parent.is_dir() else None) as tmp:
            (path,) = record_episodes(task, spec, [(seeds[0], 0)], tmp, kw.get("max_steps"))
            atomic_copy(path, out)
        print(out)
        if args.plot:
            print(plot_recording(out, args.plot))
        return None
    return evaluate(task, spec, seeds, **kw)


def record_after(task: str, spec: dict, result: dict, args) -> None:
    """--viz: the chosen episodes of `result` replayed into recordings (listed)."""
    if not args.viz:
        return
    chosen = select_episodes(result["per_episode"], args.viz_episodes)
    for path in record_episodes(task, spec, chosen, args.viz, result["max_steps"]):
        print(path)
