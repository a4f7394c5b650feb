"""`gpi study TASK`: the paper's ablations as grids of evaluations; `gpi study report`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gpi.cli.common import (
    add_executor_arguments,
    at_least_one,
    data_path,
    executor_options,
    require,
)
from gpi.cli.paths import PUSHT_DATA_ALIASES, input_path, output_path
from gpi.eval.study import run_study, study_markdown
from gpi.io import atomic_copy, write_text
from gpi.tasks.pusht.studies import PUSHT_STUDIES, pusht_study


def _cmd_study_pusht(args: argparse.Namespace) -> int:

    require("study pusht", ("gymnasium", "gym_pusht", "pymunk"), "pusht")

    run_on = executor_options(args)
    generated = [[str(Path(p).resolve()) for p in g.split(",")] for g in args.generated or ()]
    for g in generated:
        for p in g:
            if not Path(p).exists():
                raise FileNotFoundError(f"--generated {p}: no such file or folder")
        if len(set(g)) != len(g):  # one set given twice would count its demos twice
            raise ValueError(f"--generated {','.join(g)}: the same file, given twice")
    study = pusht_study(
        args.study,
        episodes=args.episodes,
        preset=args.preset,
        data=data_path(args.data),
        generated=generated,
    )
    out = Path(args.out)
    summary = run_study(
        study, out, resume=args.resume, progress=not args.quiet, log=print, **run_on
    )
    print((out / "table.md").read_text())
    for metric, f in (summary.get("findings") or {}).items():
        print(f"paper: {f['paper']}\nours ({metric}): {f['ours']} (agree: {f['agree']})")
    print(out)
    return 0


def _cmd_study_report(args: argparse.Namespace) -> int:
    doc = Path(args.out)
    pairs, copies = [], []
    for folder in args.folders:
        path = Path(folder) / "summary.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no study summary (run `gpi study` first)")
        try:
            summary = json.loads(path.read_text())
        except ValueError as exc:
            raise ValueError(f"{path}: not JSON ({exc})") from None
        if not isinstance(summary, dict) or not {"study", "points"} <= set(summary):
            raise ValueError(f"{path}: not a study summary (no study, points); rerun gpi study")
        # the figures go beside the page (a documentation site serves only its folder)
        name = f"figures/studies/{Path(folder).parent.name}_{Path(folder).name}.png"
        if any(name == n for _, n in pairs):  # a/tuned/horizon and b/tuned/horizon
            raise ValueError(f"{folder}: its figure would be {name}, as another folder's "
                             "(the page names figures by the last two folder names)")  # fmt: skip
        copies.append((Path(folder) / "figure.png", doc.parent / name))
        pairs.append((summary, name))
    try:
        body = study_markdown(pairs, header="")
    except (KeyError, TypeError, IndexError, ValueError) as exc:
        raise ValueError(f"a study summary lacks what the page needs ({type(exc).__name__}: "
                         f"{exc}); rerun gpi study") from None  # fmt: skip
    del body  # checked before anything is written
    for src, dest in copies:
        dest.parent.mkdir(parents=True, exist_ok=True)
        atomic_copy(src, dest)
    header = Path(args.header).read_text() if args.header else "# Ablation studies\n"
    write_text(doc, study_markdown(pairs, header=header))
    print(doc)
    return 0


def add_parsers(sub) -> None:

    p = sub.add_parser(
        "study",
        help="the paper's ablation studies: a grid of evaluations → JSON, table, figure",
        description="Studies (gpi study pusht --study NAME):\n"
        + "\n".join(f"  {k:<10} {v}" for k, v in PUSHT_STUDIES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ssub = p.add_subparsers(dest="task", metavar="TASK", required=True)
    s = ssub.add_parser(
        "pusht",
        help="PushT ablations on the study protocol's seeds (400000 …)",
        description="Studies:\n" + "\n".join(f"  {k:<10} {v}" for k, v in PUSHT_STUDIES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument("--study", required=True, choices=list(PUSHT_STUDIES), help="which study")
    s.add_argument(
        "--episodes",
        type=at_least_one,
        default=100,
        help="episodes per point, the study seeds' first N (default 100; noise: 10 initial "
        "states x 8 policy seeds, fewer states below 80)",
    )
    s.add_argument(
        "--preset",
        default="tuned",
        choices=["default", "tuned", "paper"],
        help="the base configuration (tuned: chosen on the tune seeds; paper: the paper's)",
    )
    s.add_argument(
        "--data",
        default=None,
        action=input_path(aliases=PUSHT_DATA_ALIASES),
        help="human demos: embedded, cache, or a .zarr path",
    )
    s.add_argument(
        "--generated",
        action=input_path(),
        nargs="+",
        default=None,
        metavar="FILE[,FILE…]",
        help="demos study: generated sets (gpi data generate pusht), each one file or "
        "several joined by commas (e.g. round 1, then round1,round2: the rounds so far)",
    )
    s.add_argument(
        "--out",
        required=True,
        action=output_path("folder"),
        help="folder: points/*.json, summary, table, figure",
    )
    s.add_argument("--resume", action="store_true", help="skip points already in --out")
    add_executor_arguments(s, "cores")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=_cmd_study_pusht)

    r = ssub.add_parser("report", help="study folders → one markdown page (docs/studies.md)")
    r.add_argument(
        "folders", nargs="+", action=input_path("folder"), help="folders written by `gpi study`"
    )
    r.add_argument("--header", default=None, help="markdown put before the studies")
    r.add_argument("--out", required=True, action=output_path(), help="the markdown file")
    r.set_defaults(func=_cmd_study_report)
