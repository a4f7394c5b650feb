"""What every command group shares: argument types, seed options, PushT policy options,
output and extra checks."""

from __future__ import annotations

import argparse

from gpi.cli.paths import input_path, output_path
from gpi.control import REFIT_FREE
from gpi.data.pusht import pusht_zarr_path
from gpi.eval.harness import check_executor
from gpi.eval.protocols import parse_seed_range
from gpi.tasks.pusht import PUSHT_PRESETS


def seed_options(args: argparse.Namespace, first: int, episodes: int) -> tuple[int, int]:
    """--seeds A:B, or --seed S --episodes N (either may be left to its default)."""

    if args.seeds is not None and (args.seed is not None or args.episodes is not None):
        raise ValueError("--seeds: give either --seeds A:B or --seed S --episodes N, not both")
    if args.seeds is not None:
        return parse_seed_range(args.seeds)
    start = first if args.seed is None else args.seed
    return start, start + (episodes if args.episodes is None else args.episodes)


def add_seed_arguments(p: argparse.ArgumentParser, seeds: str, episodes: str) -> None:
    """--seeds A:B | --seed S --episodes N, read back by `seed_options` (or, for
    PushT, `resolve_seeds`)."""
    p.add_argument("--seeds", default=None, help=seeds)
    p.add_argument("--seed", type=int, default=None, help="first seed (with --episodes)")
    p.add_argument("--episodes", type=at_least_one, default=None, help=episodes)


def add_executor_arguments(p: argparse.ArgumentParser, workers_default: str) -> None:
    """--workers, --executor local|ray, --address (read by `executor_options`)."""
    p.add_argument(
        "--workers",
        type=at_least_one,
        default=None,
        help=f"episodes run at once (default: {workers_default})",
    )
    p.add_argument(
        "--executor",
        default="local",
        choices=["local", "ray"],
        help="local (this process or a process pool) or ray (Ray tasks; a local Ray "
        "unless --address); same seeds, same per-episode results",
    )
    p.add_argument(
        "--address",
        default=None,
        help="ray: join the running cluster at this address (e.g. 10.0.0.1:6379, or auto)",
    )


def add_run_outputs(p: argparse.ArgumentParser, video: str) -> None:
    """An evaluation command's outputs and how it runs: --out (results.json), --video
    (a folder: `video` says what goes in it), the executor options and --quiet."""
    p.add_argument("--out", default=None, action=output_path(), help="results.json")
    p.add_argument("--video", default=None, action=output_path("folder"), help=video)
    add_executor_arguments(p, "1 locally, the CPUs with ray")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def executor_options(args: argparse.Namespace, workers: int | None = None) -> dict:
    """evaluate()'s workers/executor/address from the command line, checked before any
    episode runs; `workers`: the default for the local executor."""

    check_executor(args.executor, args.address)
    n = args.workers
    if n is None and args.executor == "local":
        n = workers
    return {"workers": n, "executor": args.executor, "address": args.address}


# -- PushT policy options -------------------------------------------------------------
def parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


# GPI's own parameters (gpi.control.GPIParams and its runtime options), the same flags
# for every task: (flag, field, type, help)
GPI_OPTS = [
    ("--k", "k", int, "nearest demos composed"),
    ("--beta", "beta", float, "softmax temperature (per demo step of distance)"),
    ("--weighting", "weighting", str,
     "softmax (the paper's text; default) or inverse-distance (the authors' code)"),
    ("--lambda1", "lambda1", float, "progression weight"),
    ("--lambda2", "lambda2", float, "attraction weight (fraction of the gap per step)"),
    ("--lambda2-rotation", "lambda2_rotation", float,
     "attraction weight on a driven pose's rotation (default: --lambda2)"),
    ("--projection", "projection", str, "curve (exact polyline projection) or sample"),
    ("--backend", "backend", str, "search: auto, numpy, brute, blocks (numba), tree, ann"),
    ("--stationary-tol", "stationary_tol", float,
     "a demo's pause takes the command it left with, within this many demo steps (0: off)"),
    ("--horizon", "horizon", int, "action horizon H (1: reactive)"),
    ("--horizon-mode", "horizon_mode", str,
     "ours (the K demos' flows for H steps) or authors (the nearest state's demo for H "
     "steps; followed states never searched again)"),
    ("--smoothing", "smoothing", float, "first-order smoothing alpha (1: off)"),
    ("--noise-start", "noise_start", float, "query noise sigma at the start (normalised units)"),
    ("--noise-end", "noise_end", float, "query noise sigma after annealing"),
    ("--noise-steps", "noise_steps", int, "steps over which sigma is annealed"),
    ("--noise-on", "noise_on", str, "actuated (the agent; default) or state (every coordinate)"),
    ("--subsample", "subsample", float, "fraction of demos visible per query (<= 1)"),
    ("--subsample-mode", "subsample_mode", str,
     "demos-per-query (default) or states-per-episode (the authors': drawn once)"),
    ("--suppress-steps", "suppress_steps", int, "exclude pairs used in the last M queries"),
    ("--composition", "composition", str,
     "average (the K demos' flows weighted; default) or mode (only the heaviest group of "
     "demos whose progressions agree)"),
    ("--mode-agreement", "mode_agreement", float,
     "cosine at which two demos' progressions agree (composition mode)"),
    ("--commit-margin", "commit_margin", float,
     "the last dominant demo counts this much nearer (demo steps; 0: off)"),
    ("--stall-steps", "stall_steps", int,
     "stall escape: steps over which a stall is measured (0: off)"),
    ("--stall-ratio", "stall_ratio", float,
     "a stall: the state moved less than this fraction of what the actions asked"),
    ("--stall-exclude-steps", "stall_exclude_steps", int,
     "steps a stalled stretch of the demo stays out of the search"),
    ("--stall-window", "stall_window", int, "demo samples each side of the stall's κ left out"),
    ("--plan-rate", "plan_rate", float,
     "demo samples κ advances per step while following a plan (--horizon > 1; 1: the "
     "demos' own pace)"),
]  # fmt: skip
# PushT's own fields beside them (PushTConfig)
PUSHT_OPTS = [
    ("--frame", "frame", str,
     "object (the agent in the block frame, appendix C.1's relative; default), world "
     "(absolute) or relative-action (the authors' code: world distance, block-frame "
     "actions); the older names relative / absolute are read too"),
    ("--stop-at-end", "stop_at_end", parse_bool,
     "zero progression at a demo's last state (true/false)"),
    ("--w-agent", "w_agent", float, "weight of the agent distance (/512)"),
    ("--w-block", "w_block", float, "weight of the block distance (/512)"),
    ("--w-angle", "w_angle", float, "weight of the block angle distance (/pi)"),
    ("--w-latent", "w_latent", float, "weight of the latent cosine distance (vae, pca)"),
]  # fmt: skip
POLICY_OPTS = PUSHT_OPTS + GPI_OPTS


def add_gpi_options(p: argparse.ArgumentParser) -> None:
    """GPI's parameters as flags (default: the task's preset), one set for every task."""
    g = p.add_argument_group("GPI options (override the task's preset)")
    for flag, field, typ, help_ in GPI_OPTS:
        g.add_argument(flag, dest=field, type=typ, default=None, help=help_)


def add_policy_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("policy options (override the preset)")
    g.add_argument(
        "--preset",
        default=None,
        choices=sorted(PUSHT_PRESETS),
        help="starting configuration (default: human for GPI on the human demos, chosen on "
        "the tune seeds; with --demos human+generated: generated; with a latent encoder: "
        "latent; the baselines: tuned; paper: the paper's own settings)",
    )
    for flag, field, typ, help_ in PUSHT_OPTS:
        g.add_argument(flag, dest=field, type=typ, default=None, help=help_)
    add_gpi_options(p)


# GPI flags that act only beside another setting: (field, what it needs, the test on
# the resolved configuration's flat fields)
_NEEDS = [
    ("mode_agreement", "--composition mode", lambda f: f["composition"] == "mode"),
    *[(name, "--stall-steps > 0", lambda f: f["stall_steps"] > 0)
      for name in ("stall_ratio", "stall_exclude_steps", "stall_window")],
    ("horizon_mode", "--horizon > 1", lambda f: f["horizon"] > 1),
    ("plan_rate", "--horizon > 1", lambda f: f["horizon"] > 1),
    *[(name, "--noise-start > 0", lambda f: f["noise_start"] > 0)
      for name in ("noise_end", "noise_steps", "noise_on")],
]  # fmt: skip


def refuse_inert_flags(given: dict, flat: dict) -> None:
    """A ValueError for a GPI flag given where the resolved configuration (`flat`, a
    task config's `flat()`) would not use it, naming what it needs."""
    flag = {field: f for f, field, _, _ in GPI_OPTS}
    for field, needs, acts in _NEEDS:
        if given.get(field) is not None and not acts(flat):
            raise ValueError(f"{flag[field]}: acts only with {needs} (the configuration "
                             "would ignore it)")  # fmt: skip


def pusht_config(args: argparse.Namespace):
    changes = {field: getattr(args, field) for _, field, _, _ in POLICY_OPTS}
    changes = {k: v for k, v in changes.items() if v is not None}
    config = PUSHT_PRESETS[pusht_preset(args)].replace(**changes)
    refuse_inert_flags(changes, config.flat())
    return config


def pusht_preset(args: argparse.Namespace) -> str:
    """--preset, or its default: latent with a latent encoder, generated with the human
    + generated demos, tuned for the baselines (kNN and DP: their recorded settings),
    else human (GPI on the human demos)."""
    if args.preset is not None:
        return args.preset
    if getattr(args, "obs", "state") == "pixels" and args.encoder in ("vae", "pca"):
        return "latent"
    if getattr(args, "demos", "human") == "human+generated":
        return "generated"
    return "human" if getattr(args, "policy", "gpi") == "gpi" else "tuned"


def pusht_demos(args: argparse.Namespace) -> str:
    """--demos, or its default: human+generated for GPI fitted on states with the
    default preset (or `generated`), else human (another preset is the policy it
    names, on the demos it was chosen for; pixels, baselines and policy files keep
    their own demos)."""
    if args.demos is not None:
        return args.demos
    own = args.obs == "state" and args.policy == "gpi" and not args.policy_file
    return "human+generated" if own and args.preset in (None, "generated") else "human"


def policy_file_overrides(args: argparse.Namespace) -> dict:
    """The policy options given beside --policy-file: those a fitted policy changes
    without a refit (`gpi.control.REFIT_FREE`), or a ValueError naming the others (and
    --preset, --data), which the fit fixed."""
    given = {(flag, field): getattr(args, field, None) for flag, field, _, _ in POLICY_OPTS}
    given = {k: v for k, v in given.items() if v is not None}
    fixed = [flag for (flag, field) in given if field not in REFIT_FREE]
    fixed += [flag for flag in ("--preset", "--data") if getattr(args, flag[2:], None)]
    if fixed:
        raise ValueError(
            f"--policy-file: {', '.join(fixed)} {'is' if len(fixed) == 1 else 'are'} fixed by "
            "the fit that wrote the file; refit (gpi fit pusht …) to change "
            f"{'it' if len(fixed) == 1 else 'them'}"
        )
    return {field: v for (_, field), v in given.items()}


def data_path(data: str | None):
    """None/'embedded': the demos shipped in gpi; 'cache': the downloaded copy; else a path."""
    if data in (None, "embedded"):
        return None
    if data == "cache":
        return str(pusht_zarr_path())
    return data


def add_extra_demos_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--extra-demos",
        action=input_path(),
        nargs="+",
        default=None,
        metavar="FILE",
        help="more demos (e.g. from `gpi data generate pusht`), added to --data's without "
        "refitting them (GPIPolicy.add)",
    )
    p.add_argument(
        "--extra-episodes",
        type=at_least_one,
        default=None,
        metavar="N",
        help="only the first N episodes of --extra-demos (in file order)",
    )


def extra_demos(paths: list[str] | None, episodes: int | None = None) -> list[str]:
    """--extra-demos as absolute paths (workers may run elsewhere), each checked."""
    from pathlib import Path

    if episodes is not None and not paths:
        raise ValueError("--extra-episodes: only with --extra-demos")
    out = []
    for p in paths or ():
        path = Path(p).expanduser()
        if not path.exists():
            raise FileNotFoundError(f"--extra-demos {p}: no such file or folder")
        out.append(str(path.resolve()))
    return out


def extra_demos_spec(args: argparse.Namespace) -> dict:
    """The runner spec's {"extra_demos", "extra_episodes"} from the command line
    (empty without --extra-demos)."""
    spec = {}
    paths = extra_demos(args.extra_demos, args.extra_episodes)
    if paths:
        spec["extra_demos"] = paths
        if args.extra_episodes is not None:
            spec["extra_episodes"] = args.extra_episodes
    return spec


def at_least_one(text: str) -> int:
    """argparse type: an integer >= 1 (a count of steps, workers, envs, episodes)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def require(command: str, modules: tuple[str, ...], extra: str) -> None:
    """A clear error when an optional dependency of `command` is missing."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise ValueError(
            f"{command}: needs {' and '.join(missing)}; pip install 'gpi-imitation[{extra}]'"
        )
