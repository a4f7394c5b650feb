"""Ablation studies: a grid of points, each one evaluation through the harness.

A `Study` names its points (`StudyPoint`: the runner spec, the seeds, where
it sits on the figure) and how to read them: `run_study` evaluates every
point on the `study` protocol (protocols.md) through `gpi.eval.harness`,
writes one results JSON per point (the results schema, plus a `study_point`
field), then a summary JSON, a markdown table and a figure (success with its
95% interval as a band). `resume=True` skips points whose file is already
there for the same point and seeds. `study_markdown` turns the summaries of
several studies into docs/studies.md: each figure, the table, and the paper's
finding beside ours, with the check that decides whether they agree.
"""

from __future__ import annotations

import json
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gpi.eval.harness import evaluate
from gpi.eval.stats import bootstrap_mean_ci
from gpi.io import write_json, write_text

__all__ = [
    "Study",
    "StudyPoint",
    "VERDICT_METRICS",
    "check_study_folder",
    "run_study",
    "study_summary",
    "study_table",
    "plot_study",
    "study_markdown",
    "trajectory_diversity",
]


@dataclass(frozen=True)
class StudyPoint:
    """One evaluation of a study: its file name, figure position and runner spec."""

    name: str  # unique within the study; the point's file is points/<name>.json
    x: float  # position on the figure's x axis
    series: str  # the line it belongs to
    changes: dict  # what differs from the study's base (for the table)
    spec: dict  # the harness runner's spec
    seeds: tuple[int, int]
    policy_seeds: int = 1
    group: str | None = None  # points of one group (e.g. demo subsets) are summarised together
    y: float | None = None  # the second axis of a heat map (figure "heatmap")


@dataclass(frozen=True)
class Study:
    """A named grid of points and how its figure and finding read them."""

    name: str
    task: str
    title: str
    xlabel: str
    points: list[StudyPoint]
    xscale: str = "linear"
    paper: str = ""  # the paper's finding, one sentence
    # (summary, metric) → (agree, ours), for each of VERDICT_METRICS: a fixed check
    verdict: Callable[[dict, str], tuple[bool | None, str]] | None = None
    metrics: tuple[str, ...] = ("pc_success", "avg_max_reward")  # panels of the figure
    diversity: bool = False  # points record states; diversity over policy seeds is kept
    caption: str = ""
    base: dict = field(default_factory=dict)  # the configuration the changes are made to
    figure: str = "lines"  # or "heatmap": x against each point's y, one map per metric
    ylabel: str = ""  # the heat map's second axis
    mark_x: tuple[float, str] | None = None  # a heat map's column to mark, and why
    # a runner spec → the same spec written the one way (e.g. a config with every field
    # present): resume compares these, so a file from before a new field still counts
    canonical: Callable[[dict], dict] | None = None


# the metrics every verdict is stated on (the paper reports reward; we report both)
VERDICT_METRICS = ("pc_success", "avg_max_reward")
METRIC_LABELS = {
    "pc_success": "success (%)",
    "avg_max_reward": "average max reward",
    "diversity_px": "diversity (px)",
}


def trajectory_diversity(trajectories: list[np.ndarray], n_points: int = 100) -> float:
    """Mean pairwise distance between trajectories (each (T, 2), px), each resampled
    to `n_points` points equally spaced by arc length: the mean over pairs of the
    mean pointwise Euclidean distance. 0 for identical trajectories."""
    if len(trajectories) < 2:
        raise ValueError("trajectories: need at least two to compare")
    curves = np.stack([_resample(np.asarray(t, np.float64), n_points) for t in trajectories])
    dists = [
        float(np.linalg.norm(curves[i] - curves[j], axis=1).mean())
        for i in range(len(curves))
        for j in range(i + 1, len(curves))
    ]
    return float(np.mean(dists))


def _resample(path: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    if s[-1] <= 0:  # the agent never moved
        return np.repeat(path[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, path[:, d]) for d in range(path.shape[1])], axis=1)


def _point_record(study: Study, p: StudyPoint) -> dict:
    return {
        "study": study.name,
        "point": p.name,
        "x": p.x,
        "y": p.y,
        "series": p.series,
        "group": p.group,
        "changes": p.changes,
        "spec": p.spec,
    }


def run_study(
    study: Study,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    log=print,
    **run_on,
) -> dict:
    """Evaluate every point (skipping, with `resume`, those already written for the
    same point and seeds); write points/<name>.json, summary.json, table.md and
    figure.png under `out`; return the summary. `run_on`: workers/executor/address."""
    out = Path(out)
    check_study_folder(out, study.name, resume)
    (out / "points").mkdir(parents=True, exist_ok=True)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(study.points), desc=f"study {study.name}", unit="point")
    results = []
    for p in study.points:
        path = out / "points" / f"{p.name}.json"
        record = _point_record(study, p)
        r = _done(path, record, p, study.canonical) if resume else None
        if r is None:
            artifacts: list = []
            spec = {**p.spec, "record": ["states"]} if study.diversity else p.spec
            r = evaluate(
                study.task,
                spec,
                p.seeds,
                policy_seeds=p.policy_seeds,
                max_steps=None,  # the task's own step limit (its runner's)
                protocol="study",
                progress=progress,
                artifacts=artifacts,
                **run_on,
            )
            r["study_point"] = record
            if study.diversity:
                r.update(_diversity(artifacts))
            write_json(path, r)
            if log is not None:
                log(f"{study.name} {p.name}: success {r['pc_success']:.0f}% ({r['wall_s']:.0f} s)")
        results.append(r)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    summary = study_summary(study, results)
    write_json(out / "summary.json", summary)
    write_text(out / "table.md", study_table(summary))
    plot_study(summary, out / "figure.png")
    return summary


def check_study_folder(out: Path, name: str, resume: bool) -> None:
    """Refuse, before any point runs, a folder that is a file, one that holds another
    study's points (a resume would mix two studies), and with no `resume` one that
    holds anything (its points would be rerun and overwritten)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ValueError(f"--out {out}: is a file; expected a folder")
    others = set()
    for f in sorted((out / "points").glob("*.json")):
        try:
            others.add(json.loads(f.read_text())["study_point"]["study"])
        except (OSError, ValueError, KeyError, TypeError):
            raise ValueError(
                f"--out {out}: {f} is not a study point; choose a new folder"
            ) from None
    others.discard(name)
    if others:
        raise ValueError(f"--out {out}: holds the points of study {sorted(others)[0]!r}, not "
                         f"{name!r}; choose a new folder")  # fmt: skip
    if not resume and any(out.iterdir()):
        raise ValueError(f"--out {out}: exists and is not empty; --resume continues the study "
                         "there (points already run are kept), or choose a new folder")  # fmt: skip


def _done(path: Path, record: dict, p: StudyPoint, canonical=None) -> dict | None:
    """The point's results when its file holds this very evaluation (the same runner
    spec, seeds and policy seeds), else None. What only places the point on the page
    (its series, x, the changes shown) is updated in the file, not rerun."""
    if not path.is_file():
        return None
    try:
        r = json.loads(path.read_text())
        old = r["study_point"]["spec"]
        same = _plain(old, canonical) == _plain(p.spec, canonical)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not same or tuple(r.get("seeds", ())) != tuple(p.seeds):
        return None
    if r.get("policy_seeds") != p.policy_seeds:
        return None
    record = json.loads(json.dumps(record))
    if r["study_point"] != record:
        r["study_point"] = record
        write_json(path, r)
    return r


def _plain(spec: dict, canonical) -> dict:
    spec = canonical(spec) if canonical is not None else spec
    return json.loads(json.dumps(spec))


def _diversity(artifacts: list[dict]) -> dict:
    """Per env seed: the diversity of the agent paths over its policy seeds; then the
    mean over env seeds with a bootstrap interval."""
    by_seed: dict[int, list] = {}
    for a in artifacts:
        by_seed.setdefault(a["seed"], []).append(a["_states"][:, :2])
    per_seed = {s: trajectory_diversity(t) for s, t in sorted(by_seed.items()) if len(t) > 1}
    values = list(per_seed.values())
    return {
        "diversity_px": float(np.mean(values)) if values else None,
        "diversity_px_ci95": bootstrap_mean_ci(values) if values else None,
        "diversity_per_seed_px": {str(k): v for k, v in per_seed.items()},
    }


_KEEP = ("pc_success", "pc_success_ci95", "avg_max_reward", "avg_max_reward_ci95",
         "n_episodes", "diversity_px", "diversity_px_ci95", "wall_s")  # fmt: skip


def study_summary(study: Study, results: list[dict]) -> dict:
    """One row per point (and per group: the mean and spread over its points)."""
    rows = []
    for r in results:
        sp = r["study_point"]
        rows.append(
            {
                **{k: sp[k] for k in ("point", "x", "series", "group", "changes")},
                "y": sp.get("y"),
                **{k: r.get(k) for k in _KEEP},
                "n_demo_states": r["latency_us"]["n_demo_states"],
                "latency_p50_us": r["latency_us"]["p50"],
            }
        )
    groups = []
    for g in dict.fromkeys(row["group"] for row in rows if row["group"] is not None):
        members = [row for row in rows if row["group"] == g]
        row = {
            "group": g,
            "series": members[0]["series"],
            "x": float(np.mean([m["x"] for m in members])),
            "n_points": len(members),
            "n_demo_states_mean": float(np.mean([m["n_demo_states"] for m in members])),
        }
        for metric in VERDICT_METRICS:
            v = np.array([m[metric] for m in members], dtype=float)
            row.update({f"{metric}_mean": float(v.mean()), f"{metric}_min": float(v.min()),
                        f"{metric}_max": float(v.max())})  # fmt: skip
        groups.append(row)
    first = results[0] if results else {}
    summary = {
        "study": study.name,
        "task": study.task,
        "title": study.title,
        "protocol": "study",
        "seeds": first.get("seeds"),
        "policy_seeds": first.get("policy_seeds"),
        "xlabel": study.xlabel,
        "xscale": study.xscale,
        "figure": study.figure,
        "ylabel": study.ylabel,
        "mark_x": list(study.mark_x) if study.mark_x else None,
        "metrics": list(study.metrics),
        "caption": study.caption,
        "paper": study.paper,
        "base": study.base,
        "points": rows,
        "groups": groups,
        "versions": first.get("versions"),
    }
    if study.verdict is not None and rows:
        summary["findings"] = {}
        for metric in VERDICT_METRICS:
            agree, ours = study.verdict(summary, metric)
            summary["findings"][metric] = {"paper": study.paper, "ours": ours, "agree": agree}
    return summary


def _ci(v) -> str:
    return f"[{v[0]:.0f}, {v[1]:.0f}]" if v else ""


def study_table(summary: dict) -> str:
    """Markdown: one row per point; then the groups (mean and spread over their points)."""
    div = any(r.get("diversity_px") is not None for r in summary["points"])
    head = (
        "| point | change | episodes | pc_success [95% CI] | avg_max_reward [95% CI] "
        "| demo states |"
    )
    rule = "|---|---|---|---|---|---|"
    if div:
        head, rule = head + " diversity (px) [95% CI] |", rule + "---|"
    lines = [f"### {summary['title']}", "", head, rule]
    for r in summary["points"]:
        rci = r.get("avg_max_reward_ci95")
        reward = f"{r['avg_max_reward']:.3f}" + (f" [{rci[0]:.3f}, {rci[1]:.3f}]" if rci else "")
        row = (
            f"| {r['point']} | `{json.dumps(r['changes'])}` | {r['n_episodes']} "
            f"| {r['pc_success']:.0f} {_ci(r['pc_success_ci95'])} "
            f"| {reward} | {r['n_demo_states']:,} |"
        )
        if div:
            lo, hi = r["diversity_px_ci95"] or (0, 0)
            row += f" {r['diversity_px']:.1f} [{lo:.1f}, {hi:.1f}] |"
        lines.append(row)
    if summary["groups"]:
        lines += [
            "",
            "| group | points | demo states (mean) | pc_success mean (min – max) "
            "| avg_max_reward mean (min – max) |",
            "|---|---|---|---|---|",
        ]
        for g in summary["groups"]:
            lines.append(
                f"| {g['group']} | {g['n_points']} | {g['n_demo_states_mean']:,.0f} "
                f"| {g['pc_success_mean']:.1f} ({g['pc_success_min']:.0f} – "
                f"{g['pc_success_max']:.0f}) | {g['avg_max_reward_mean']:.3f} "
                f"({g['avg_max_reward_min']:.3f} – {g['avg_max_reward_max']:.3f}) |"
            )
    return "\n".join(lines) + "\n"


def plot_study(summary: dict, path: str | Path) -> Path:
    """One panel per metric (success, average max reward, …): against x, one line per
    series, the 95% interval as a band, grouped points drawn as dots with their mean
    and spread; or (figure "heatmap") one map of x against y per metric."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = summary["metrics"]
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(max(6.4, 5.2 * len(metrics)), 4.2), squeeze=False
    )
    for ax, metric in zip(axes[0], metrics):
        if summary.get("figure") == "heatmap":
            _heatmap(fig, ax, summary, metric)
        else:
            _lines(ax, summary, metric)
    a, b = summary["seeds"] or (0, 0)
    preset = (summary.get("base") or {}).get("preset")
    at = f", {preset} preset" if preset else ""
    title = textwrap.fill(f"{summary['title']} (study seeds {a}–{b - 1}{at})", 90)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def _lines(ax, summary: dict, metric: str) -> None:
    xs = sorted({r["x"] for r in summary["points"]})
    for series in dict.fromkeys(r["series"] for r in summary["points"]):
        rows = sorted((r for r in summary["points"] if r["series"] == series), key=lambda r: r["x"])
        grouped = [g for g in summary["groups"] if g["series"] == series]
        if grouped and f"{metric}_mean" in grouped[0]:
            grouped.sort(key=lambda g: g["x"])
            x = [g["x"] for g in grouped]
            (line,) = ax.plot(x, [g[f"{metric}_mean"] for g in grouped], "-o", label=series)
            ax.fill_between(
                x, [g[f"{metric}_min"] for g in grouped], [g[f"{metric}_max"] for g in grouped],
                color=line.get_color(), alpha=0.2,
            )  # fmt: skip
            ax.plot(
                [r["x"] for r in rows], [r[metric] for r in rows], ".",
                color=line.get_color(), alpha=0.5,
            )  # fmt: skip
            continue
        x = [r["x"] for r in rows]
        y = [r[metric] for r in rows]
        (line,) = ax.plot(x, y, "-o", label=series)
        ci = [r.get(f"{metric}_ci95") for r in rows]
        if all(c is not None for c in ci):
            ax.fill_between(
                x, [c[0] for c in ci], [c[1] for c in ci], color=line.get_color(), alpha=0.2
            )
    if summary["xscale"] == "symlog":  # linear near 0 (σ = 0 is a point)
        ax.set_xscale("symlog", linthresh=min(x for x in xs if x > 0))
    else:
        ax.set_xscale(summary["xscale"])
    if len(xs) <= 8:
        ax.set_xticks(xs, [f"{x:g}" for x in xs])
        ax.minorticks_off()
    ax.set_xlabel(summary["xlabel"])
    ax.set_ylabel(METRIC_LABELS.get(metric, metric))
    ax.grid(alpha=0.3)
    if len({r["series"] for r in summary["points"]}) > 1:
        ax.legend(fontsize=7)


def _heatmap(fig, ax, summary: dict, metric: str) -> None:
    from matplotlib.patches import Rectangle

    rows = summary["points"]
    xs = sorted({r["x"] for r in rows})
    ys = sorted({r["y"] for r in rows})
    grid = np.full((len(ys), len(xs)), np.nan)
    for r in rows:
        grid[ys.index(r["y"]), xs.index(r["x"])] = r[metric]
    hi = 100.0 if metric == "pc_success" else 1.0
    im = ax.imshow(grid, origin="lower", cmap="viridis", vmin=0.0, vmax=hi, aspect="auto")
    for i in range(len(ys)):
        for j in range(len(xs)):
            v = grid[i, j]
            text = "" if np.isnan(v) else (f"{v:.0f}" if metric == "pc_success" else f"{v:.2f}")
            ax.text(j, i, text, ha="center", va="center", fontsize=8,
                    color="white" if v < 0.6 * hi else "black")  # fmt: skip
    mark = summary.get("mark_x")
    if mark and mark[0] in xs:
        j = xs.index(mark[0])
        ax.add_patch(
            Rectangle(
                (j - 0.5, -0.5),
                1.0,
                len(ys),
                fill=False,
                hatch="//",
                edgecolor="red",
                linewidth=1.5,
            )  # fmt: skip
        )
        ax.text(j, len(ys) - 0.45, mark[1], ha="center", va="bottom", fontsize=7, color="red")
    ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
    ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
    ax.set_xlabel(summary["xlabel"])
    ax.set_ylabel(summary.get("ylabel") or "y")
    ax.set_title(METRIC_LABELS.get(metric, metric), fontsize=9)
    fig.colorbar(im, ax=ax, shrink=0.85)


_VERDICT_WORDS = {True: "agree", False: "disagree", None: "inconclusive"}


def study_markdown(summaries: list[tuple[dict, str]], header: str = "") -> str:
    """docs/studies.md: the verdict table (study × preset × metric), then per study
    its figures (one per preset; paths relative to the document), the paper's finding
    beside ours on each metric, the caption and the tables."""
    lines = [header.rstrip(), ""] if header else []
    by_study: dict[str, list[tuple[dict, str]]] = {}
    for summary, figure in summaries:
        by_study.setdefault(summary["study"], []).append((summary, figure))
    lines += ["## Verdicts", "",
              "| study | preset | metric | verdict | ours |", "|---|---|---|---|---|"]  # fmt: skip
    for items in by_study.values():
        for summary, metric, f in _findings(items):
            lines.append(
                f"| {summary['title']} | {_preset(summary)} | {metric} "
                f"| **{_VERDICT_WORDS[f['agree']]}** | {f['ours']} |"
            )
    lines.append("")
    for items in by_study.values():
        first = items[0][0]
        lines += [f"## {first['title']}", ""]
        if first.get("caption"):
            lines += [f"*{first['caption']}*", ""]
        if first.get("paper"):
            lines += [f"- **Paper:** {first['paper']}"]
        for summary, metric, f in _findings(items):
            lines.append(
                f"- **Ours, {_preset(summary)}, {metric}:** {f['ours']} "
                f"(**{_VERDICT_WORDS[f['agree']]}**)"
            )
        lines.append("")
        for summary, figure in items:
            lines += [f"![{summary['study']}, {_preset(summary)}]({figure})", ""]
        for summary, _ in items:
            lines += [
                f"<details><summary>{first['title']}, {_preset(summary)} preset: every "
                "point</summary>",
                "",
                study_table(summary).split("\n", 2)[2],
                "</details>",
                "",
            ]
    return "\n".join(lines)


def _findings(items):
    """(summary, metric, finding) of each preset's summary of one study, in order."""
    for summary, _ in items:
        for metric, f in (summary.get("findings") or {}).items():
            yield summary, metric, f


def _preset(summary: dict) -> str:
    return (summary.get("base") or {}).get("preset") or "base"
