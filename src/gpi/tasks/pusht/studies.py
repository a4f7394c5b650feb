"""The paper's PushT ablations (section "Ablations") as study grids for `gpi.eval.study`.

Every point starts from a preset (default: tuned) and changes one thing; each
is an evaluation on the `study` protocol's seeds (400000 …, the first N).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpi.data.pusht import load_pusht_lowdim
from gpi.eval.study import Study, StudyPoint
from gpi.tasks.pusht.config import PUSHT_PRESETS, PushTConfig
from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS

__all__ = ["PUSHT_STUDIES", "pusht_study", "demo_subsets"]

# name → one line for `gpi study --help`
PUSHT_STUDIES = {
    "horizon": "action horizon H in {1, 2, 4, 8, 16}",
    "k-frame": "K in {1, 3, 5, 10} x {relative, absolute} states",
    "demos": "random subsets of the human demos (10 … 206, five per size) x frame, "
    "then human + generated sets (--generated)",
    "noise": "constant query noise sigma in {0 … 0.2}: score and trajectory diversity",
    "lambdas": "lambda1 in {0, 0.5, 1, 1.5, 2} x lambda2 in {0, 0.5, 1, 1.5, 1.9}",
    "subsample": "fraction of demos visible per query in {0.25, 0.5, 0.75, 1}",
}
DEMO_SIZES = (10, 25, 50, 100, 206)
SUBSETS_PER_SIZE = 5
NOISE_SIGMAS = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
NOISE_POLICY_SEEDS = 8


def demo_subsets(n_total: int, size: int, n_subsets: int, seed: int = 0) -> list[list[int]]:
    """`n_subsets` random subsets of `size` episodes out of `n_total` (sorted indices),
    drawn from (seed, size); the whole set once when `size` is all of them."""
    if size >= n_total:
        return [list(range(n_total))]
    rng = np.random.default_rng([seed, size])
    return [sorted(rng.choice(n_total, size, replace=False).tolist()) for _ in range(n_subsets)]


def pusht_study(
    name: str,
    episodes: int = 100,
    preset: str = "tuned",
    data: str | None = None,
    generated=(),
) -> Study:
    """The study `name` (one of PUSHT_STUDIES) with `episodes` per point (noise: 10
    initial states × 8 policy seeds, fewer states when `episodes` < 80).

    `generated` (demos study): sets of generated files, each a list of paths (e.g.
    [round1], [round1, round2]: the rounds so far), added to all human demos."""
    generated = [[str(f) for f in ([g] if isinstance(g, (str, Path)) else g)] for g in generated]
    if name not in PUSHT_STUDIES:
        raise ValueError(f"study: expected one of {sorted(PUSHT_STUDIES)}, got {name!r}")
    if generated and name != "demos":
        raise ValueError("generated: only the demos study uses generated demonstrations")
    base = PUSHT_PRESETS[preset]
    start = PUSHT_PROTOCOLS["study"].seeds[0]
    seeds = (start, start + episodes)
    if episodes > PUSHT_PROTOCOLS["study"].seeds[1] - start:
        raise ValueError(f"episodes: the study protocol has {PUSHT_PROTOCOLS['study'].seeds} seeds")
    grid = _Grid(name, preset, base, data, episodes, start, seeds, generated)
    return _BUILDERS[name](grid)


@dataclass(frozen=True)
class _Grid:
    """What the points of one study share: its name, the preset they change, the data,
    the episodes per point and the seeds, the generated sets (demos study)."""

    name: str
    preset: str
    base: PushTConfig
    data: str | None
    episodes: int
    start: int  # the study protocol's first seed
    seeds: tuple[int, int]
    generated: list[list[str]]

    def point(
        self, label, x, series, changes, spec_extra=None, seeds=None, policy_seeds=1, group=None
    ) -> StudyPoint:
        """A point: the base preset with `changes` (keys with a leading "_" are shown,
        not configuration), evaluated on `seeds` (default: the study's)."""
        config_changes = {k: v for k, v in changes.items() if not k.startswith("_")}
        cfg: PushTConfig = self.base.replace(**config_changes)
        spec = {"config": cfg.to_dict(), "data": self.data, **(spec_extra or {})}
        shown = {k.lstrip("_"): v for k, v in changes.items()}
        seeds = self.seeds if seeds is None else seeds
        return StudyPoint(label, float(x), series, shown, spec, seeds, policy_seeds, group)

    @property
    def common(self) -> dict:
        """The Study fields every study fills the same way."""
        return {
            "name": self.name,
            "task": "pusht",
            "base": {"preset": self.preset, **self.base.to_dict()},
        }


def _horizon_study(g: _Grid) -> Study:
    pts = [g.point(f"H={h}", h, g.preset, {"horizon": h}) for h in (1, 2, 4, 8, 16)]
    return Study(
        title="Action horizon",
        xlabel="action horizon H (steps per query)",
        xscale="log",
        points=pts,
        paper="Performance remains stable for horizons up to 16.",
        verdict=_stable_verdict("H", 1),
        caption="H − 1 steps follow the same demos' flows after each query (appendix C).",
        **g.common,
    )


def _k_frame_study(g: _Grid) -> Study:
    pts = [
        g.point(f"K={k},{frame}", k, frame, {"k": k, "frame": frame})
        for frame in ("relative", "absolute")
        for k in (1, 3, 5, 10)
    ]
    return Study(
        title="Neighbours K and state representation",
        xlabel="nearest demonstrations composed K",
        xscale="log",
        points=pts,
        paper="The curves for K = 1, 3, 5, 10 nearly overlap in both relative and absolute "
        "states; relative states score slightly higher.",
        verdict=_k_frame_verdict,
        **g.common,
    )


def _demos_study(g: _Grid) -> Study:
    states, _ = load_pusht_lowdim(g.data)
    lengths = np.array([len(s) for s in states])
    pts = []
    for frame in ("relative", "absolute"):
        for size in DEMO_SIZES:
            for j, subset in enumerate(demo_subsets(len(states), size, SUBSETS_PER_SIZE)):
                pts.append(
                    g.point(
                        f"demos={size},{frame},subset={j}",
                        int(lengths[subset].sum()),
                        f"human, {frame}",
                        {"frame": frame, "_n_demos": size, "_subset": j},
                        {"demo_episodes": subset} if size < len(states) else None,
                        group=f"human {size}, {frame}",
                    )
                )
    # series say the paper's names (relative / absolute) for gpi.frames' object / world
    paper_name = {"object": "relative", "world": "absolute"}.get(g.base.frame, g.base.frame)
    pts += _generated_points(g.point, g.generated, int(lengths.sum()), paper_name)
    return Study(
        title="Number of demonstrations (human subsets, then human + generated)",
        xlabel="demonstration states (log)",
        xscale="log",
        points=pts,
        paper="Success rises as the demonstrations grow from 1K to 20K, then saturates; "
        "relative states help most when demonstrations are few.",
        verdict=_demos_verdict,
        caption="Human: five random subsets per size (dots), their mean (line) and range "
        "(band). Generated: GPI's successful rollouts on reserved seeds (gpi data generate "
        "pusht), added to all 206 human demos; each set's last file at a quarter, half and "
        "all of its episodes.",
        **g.common,
    )


def _noise_study(g: _Grid) -> Study:
    n_init = 10 if g.episodes >= 80 else max(1, g.episodes // NOISE_POLICY_SEEDS)
    pts = [
        g.point(
            f"sigma={s:g}",
            s,
            g.preset,
            {"noise_start": s, "noise_end": s},
            seeds=(g.start, g.start + n_init),
            policy_seeds=NOISE_POLICY_SEEDS,
        )
        for s in NOISE_SIGMAS
    ]
    return Study(
        title="Query noise: score and diversity",
        xlabel="noise σ (normalised units; × 512 px)",
        xscale="symlog",
        points=pts,
        metrics=("pc_success", "diversity_px"),
        diversity=True,
        paper="Larger noise increases trajectory diversity but degrades performance.",
        verdict=_noise_verdict,
        caption=f"Constant Gaussian noise on the agent coordinates of each query; "
        f"{n_init} initial states × {NOISE_POLICY_SEEDS} policy seeds. Diversity: for "
        "each initial state, the mean over pairs of its 8 rollouts of the mean distance "
        "(px) between their agent paths, each resampled to 100 points by arc length "
        "(episodes end at success, so lengths differ); then the mean over initial "
        "states (bootstrap 95% interval).",
        **g.common,
    )


def _lambdas_study(g: _Grid) -> Study:
    pts = [
        g.point(f"l1={a:g},l2={b:g}", a, f"λ2={b:g}", {"lambda1": a, "lambda2": b})
        for b in (0.0, 0.5, 1.0, 1.5, 1.9)
        for a in (0.0, 0.5, 1.0, 1.5, 2.0)
    ]
    return Study(
        title="Progression λ1 × attraction λ2",
        xlabel="progression weight λ1",
        points=pts,
        paper="Scores stay consistently high across a wide range of weightings.",
        verdict=_lambdas_verdict,
        caption="λ2 < 2 keeps the attraction stable (it removes λ2 of the gap per step).",
        **g.common,
    )


def _subsample_study(g: _Grid) -> Study:
    pts = [
        g.point(f"subsample={f:g}", f, g.preset, {"subsample": f}) for f in (0.25, 0.5, 0.75, 1.0)
    ]
    return Study(
        title="Demonstrations visible per query (random subsampling)",
        xlabel="fraction of demonstrations visible per query",
        points=pts,
        paper="Randomly subsampling the demonstrations at each inference can improve "
        "performance (one sentence; no figure).",
        verdict=_subsample_verdict,
        caption="Each query sees a fresh random subset of the demonstrations (a mask).",
        **g.common,
    )


# study name → its builder (the names of PUSHT_STUDIES)
_BUILDERS = {
    "horizon": _horizon_study,
    "k-frame": _k_frame_study,
    "demos": _demos_study,
    "noise": _noise_study,
    "lambdas": _lambdas_study,
    "subsample": _subsample_study,
}


def _generated_points(point, sets, n_human_states: int, frame: str) -> list[StudyPoint]:
    """Human (all) + each generated set (a list of files, e.g. the rounds so far): its
    earlier files whole and its last file at the first quarter, half and all of its
    episodes; one series per set, named by its files."""
    pts = []
    cache: dict[str, np.ndarray] = {}
    for files in sets:
        for f in files:
            if f not in cache:
                cache[f] = np.array([len(s) for s in load_pusht_lowdim(f)[0]])
        names = " + ".join(Path(f).stem for f in files)
        head_eps = sum(cache[f].size for f in files[:-1])
        head_states = sum(int(cache[f].sum()) for f in files[:-1])
        last = cache[files[-1]]
        for frac in (0.25, 0.5, 1.0):
            n = max(1, int(round(frac * last.size)))
            pts.append(
                point(
                    f"generated,{names.replace(' + ', '+')},episodes={head_eps + n}",
                    n_human_states + head_states + int(last[:n].sum()),
                    f"human + {names}, {frame}",
                    {"_generated": names, "_generated_episodes": head_eps + n},
                    {"extra_demos": list(files), "extra_episodes": head_eps + n},
                )
            )
    return pts


# -- verdicts: the paper's claim as a check on our summary ------------------------------
def _overlap(a, b) -> bool:
    return a[0] <= b[1] and b[0] <= a[1]


def _rows(summary, series=None):
    return [r for r in summary["points"] if series is None or r["series"] == series]


def _stable_verdict(var: str, ref: float):
    def verdict(summary):
        rows = _rows(summary)
        base = next(r for r in rows if r["x"] == ref)
        inside = [r for r in rows if _overlap(r["pc_success_ci95"], base["pc_success_ci95"])]
        lo = min(rows, key=lambda r: r["pc_success"])
        hi = max(rows, key=lambda r: r["pc_success"])
        ours = (
            f"success {lo['pc_success']:.0f}% ({lo['point']}) to {hi['pc_success']:.0f}% "
            f"({hi['point']}); {len(inside)} of {len(rows)} intervals overlap {var}={ref:g}'s"
        )
        return len(inside) == len(rows), ours

    return verdict


def _k_frame_verdict(summary):
    """Agree: within each frame every K's interval overlaps the best K's, and relative
    is higher than absolute by a little (mean gap under 15 points: 'slightly')."""
    parts, flat = [], True
    means = {}
    for frame in ("relative", "absolute"):
        rows = _rows(summary, frame)
        if not rows:
            continue
        best = max(rows, key=lambda r: r["pc_success"])
        inside = sum(_overlap(r["pc_success_ci95"], best["pc_success_ci95"]) for r in rows)
        flat &= inside == len(rows)
        means[frame] = float(np.mean([r["pc_success"] for r in rows]))
        parts.append(
            f"{frame}: {min(r['pc_success'] for r in rows):.0f}–{best['pc_success']:.0f}% over K "
            f"({inside}/{len(rows)} intervals overlap the best)"
        )
    gap = means.get("relative", np.nan) - means.get("absolute", np.nan)
    slight = 0 <= gap < 15
    parts.append(
        f"mean relative {means.get('relative', np.nan):.0f}% vs absolute "
        f"{means.get('absolute', np.nan):.0f}%"
        + ("" if slight else " (not slightly higher: the tuned preset was chosen in the "
           "relative frame, and the absolute one is far from it)")
    )  # fmt: skip
    return bool(flat and slight), "; ".join(parts)


def _demos_verdict(summary):
    """Agree: the mean over subsets rises from the smallest to the largest human set in
    both frames (what the generated points do is said beside it)."""
    groups = summary["groups"]
    parts, rises = [], True
    for frame in ("relative", "absolute"):
        g = sorted((x for x in groups if x["series"] == f"human, {frame}"), key=lambda x: x["x"])
        if len(g) < 2:
            continue
        rises &= g[-1]["pc_success_mean"] > g[0]["pc_success_mean"]
        parts.append(
            f"human {frame}: {g[0]['pc_success_mean']:.0f}% at {g[0]['x']:,.0f} states → "
            f"{g[-1]['pc_success_mean']:.0f}% at {g[-1]['x']:,.0f}"
        )
    gen = _rows(summary)
    gen = [r for r in gen if r["series"].startswith("human + ")]  # every generated set
    if gen:
        best = max(gen, key=lambda r: r["pc_success"])
        last = max(gen, key=lambda r: r["x"])
        low = min(gen, key=lambda r: r["pc_success"])
        parts.append(
            f"human + generated: {low['pc_success']:.0f}–{best['pc_success']:.0f}% from "
            f"{min(r['n_demo_states'] for r in gen):,} to {last['n_demo_states']:,} states, "
            f"best at {best['n_demo_states']:,}, {last['pc_success']:.0f}% at the largest"
        )
        if last["pc_success_ci95"][1] < best["pc_success_ci95"][0]:
            parts.append("past the best, success falls where the paper saw a plateau")
    return rises, "; ".join(parts)


def _noise_verdict(summary):
    rows = sorted(_rows(summary), key=lambda r: r["x"])
    div = [r["diversity_px"] for r in rows]
    rho = _spearman([r["x"] for r in rows], div)
    drop = rows[-1]["pc_success"] < rows[0]["pc_success"]
    ours = (
        f"diversity {div[0]:.1f} px at σ={rows[0]['x']:g} → {div[-1]:.1f} px at "
        f"σ={rows[-1]['x']:g} (Spearman {rho:.2f}); success {rows[0]['pc_success']:.0f}% → "
        f"{rows[-1]['pc_success']:.0f}%"
    )
    return bool(rho > 0.5 and drop), ours


def _lambdas_verdict(summary):
    rows = _rows(summary)
    best = max(rows, key=lambda r: r["pc_success"])
    near = [r for r in rows if _overlap(r["pc_success_ci95"], best["pc_success_ci95"])]
    worst = min(rows, key=lambda r: r["pc_success"])
    ours = (
        f"{len(near)} of {len(rows)} weightings are within the best's interval "
        f"(best {best['pc_success']:.0f}% at {best['point']}, worst {worst['pc_success']:.0f}% "
        f"at {worst['point']})"
    )
    return len(near) >= len(rows) / 2, ours


def _subsample_verdict(summary):
    rows = sorted(_rows(summary), key=lambda r: r["x"])
    full = next(r for r in rows if r["x"] == 1.0)
    best = max(rows, key=lambda r: (r["pc_success"], r["x"] == 1.0))  # a tie: all demos
    ours = f"all demos {full['pc_success']:.0f}%; best {best['pc_success']:.0f}% at {best['point']}"
    if best["x"] == 1.0:
        return False, ours + " (no fraction improves on all demos)"
    if _overlap(best["pc_success_ci95"], full["pc_success_ci95"]):
        return None, ours + " (within the interval of all demos: not shown either way)"
    return True, ours


def _spearman(x, y) -> float:
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    if rx.std() == 0 or ry.std() == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])
