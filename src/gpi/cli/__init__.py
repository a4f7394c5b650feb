"""`gpi` command line: parse, call the library, print. One module per command group
(data, evaluate, train, bench); heavy optional imports (torch, simulators) stay inside
the commands that need them, so `gpi --help` and the bare package load without them."""

from __future__ import annotations

import argparse
import logging
import sys
import warnings

import gpi
from gpi.cli import bench, data, evaluate, study, train
from gpi.cli.paths import (
    check_parent_options,
    chosen_parsers,
    guard_paths,
    mark_commands,
    output_path,
)
from gpi.examples.handover import run_handover_example
from gpi.examples.y2d import run_example2d
from gpi.search.warmup import DEFAULT_SET, KERNEL_SETS
from gpi.warmup import compile_kernels

__all__ = ["build_parser", "main"]


def _cmd_example2d(args: argparse.Namespace) -> int:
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


def _cmd_example(args: argparse.Namespace) -> int:

    m = run_handover_example(args.out, n_motions=args.motions, seed=args.seed)
    for name in ("gpi", "replay"):
        r = m[name]
        print(f"{name:>7}: handovers {r['handovers']}/{m['n_motions']}, timing error mean "
              f"{r['timing_error_s_mean']:.2f} s (median {r['timing_error_s_median']:.2f}, "
              f"p90 {r['timing_error_s_p90']:.2f}), mean |phase lag| "
              f"{r['mean_abs_phase_lag_s']:.2f} s")  # fmt: skip
    print(args.out)
    return 0


def _cmd_warmup(args: argparse.Namespace) -> int:
    sets = KERNEL_SETS if args.all else tuple(args.set or (DEFAULT_SET,))
    seconds = compile_kernels(progress=not args.quiet, kernel_sets=sets)
    print(f"search kernels ready ({seconds:.1f} s; cached by numba for this machine)")
    return 0


def _cmd_version(args: argparse.Namespace) -> int:

    print(gpi.__version__)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpi",
        description="Geometry-aware Policy Imitation: training-free policies from demonstrations.",
    )
    parser.add_argument("--version", action="version", version=f"gpi-imitation {gpi.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")

    p = sub.add_parser(
        "example2d",
        help="the paper's 2D Y example: demos, energy, flow fields, rollouts (PNG + JSON)",
        description="Write the four panels of the paper's Figure 2 and metrics.json.",
    )
    p.add_argument("--out", required=True, help="output folder", action=output_path("folder"))
    p.add_argument("--steps", type=int, default=120, help="rollout steps (default 120)")
    p.add_argument("--k", type=int, default=3, help="nearest demos composed (default 3)")
    p.add_argument("--beta", type=float, default=1.0, help="softmax temperature (default 1)")
    p.add_argument("--lambda1", type=float, default=1.0, help="progression weight (default 1)")
    p.add_argument("--lambda2", type=float, default=0.5, help="attraction weight (default 0.5)")
    p.set_defaults(func=_cmd_example2d)

    p = sub.add_parser(
        "example",
        help="worked examples: handover (phase synchronisation with a simulated hand)",
        description="handover: a planar robot synchronises its phase with a simulated "
        "human hand from one demonstration; phases.png, timing.png and metrics.json "
        "(timing error and phase lag against a time-indexed replay).",
    )
    p.add_argument("name", choices=["handover"], help="the example")
    p.add_argument("--out", required=True, help="output folder", action=output_path("folder"))
    p.add_argument("--motions", type=int, default=100, help="random hand motions (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the hand motions (default 0)")
    p.set_defaults(func=_cmd_example)

    for group in (data, evaluate, study, train, bench):
        group.add_parsers(sub)

    p = sub.add_parser(
        "warmup",
        help="compile the search kernels now (once per machine; `make install` runs it)",
        description="Compile the search kernels a policy uses, with a progress bar (by "
        "default the set the default policy uses: blocks on float32 demo states). Without "
        "it the first policy on a machine answers on the numpy path while the kernels it "
        "would use compile in the background.",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--set", action="append", choices=KERNEL_SETS, default=None,
                   help=f"a kernel set, BACKEND/PRECISION (repeatable; default {DEFAULT_SET})")
    p.add_argument("--all", action="store_true", help="every kernel set")  # fmt: skip
    p.set_defaults(func=_cmd_warmup)

    p = sub.add_parser("version", help="print the gpi version")
    p.set_defaults(func=_cmd_version)
    return mark_commands(parser)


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


class _Terminated(BaseException):
    """SIGTERM, raised where the process was (a BaseException, as KeyboardInterrupt:
    no `except Exception` of a library swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _one_line(exc: BaseException) -> str:
    """An exception as one line: an OSError as 'strerror: filename' (its repr names
    errno), anything else as its message."""
    if isinstance(exc, OSError) and not isinstance(exc, FileNotFoundError) and exc.strerror:
        where = f": {exc.filename}" if exc.filename else ""
        return f"{exc.strerror}{where}"
    if isinstance(exc, FileNotFoundError) and exc.strerror and exc.filename:
        return f"{exc.filename}: no such file or folder"
    return " ".join(str(exc).split("\n")) or type(exc).__name__


def _exit_on_sigterm() -> None:
    """SIGTERM leaves as SIGINT does: by an exception, so every writer's cleanup runs
    (a staged `.DEST.xxxx` folder is removed; the default handler left it behind)."""
    import signal
    import threading

    def stop(signum, frame):
        raise _Terminated(signum)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, stop)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv_ = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(evaluate.split_env_task(_join_seed_values(argv_)))
    if args.command is None:
        parser.print_help()
        return 2
    _exit_on_sigterm()
    command = chosen_parsers(parser, args)[-1].prog  # "gpi data convert"
    try:
        check_parent_options(chosen_parsers(parser, args), argv_)
        guard_paths(parser, args)  # before any work: nothing overwritten, nothing mixed
        return args.func(args)
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return 130
    except _Terminated as exc:
        print(f"{command}: terminated (signal {exc.signum})", file=sys.stderr)
        return 128 + exc.signum
    except (ValueError, OSError, ConnectionError) as exc:
        print(f"{command}: error: {_one_line(exc)}", file=sys.stderr)
        # the one line is the message: a reader's library may leave coroutines and
        # futures whose failure Python reports as it shuts down (zarr's event loop:
        # up to 450 lines for one damaged chunk); nothing of ours is lost by muting it
        if argv is None:  # the process's own command line: it ends after this
            logging.getLogger("asyncio").disabled = True
            sys.unraisablehook = lambda unraisable: None
            warnings.filterwarnings("ignore", message="coroutine .* was never awaited")
        return 2
