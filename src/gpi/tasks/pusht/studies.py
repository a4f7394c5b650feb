"""The paper's PushT ablations (section "Ablations") as study grids for `gpi.eval.study`.

Every point starts from a preset (tuned, or the paper's own settings: `paper`)
and changes one thing; each is an evaluation on the `study` protocol's seeds
(400000 …, the first N). Beside our options, each study has the variant the
paper's authors' released code runs (`VARIANT_EPISODES` episodes per point):
the `relative-action` frame, the authors' horizon, noise on every coordinate
in their units, demo states subsampled once per episode. Every verdict is a
fixed check, stated on success and on average max reward.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpi.data.pusht import load_pusht_lowdim
from gpi.eval.study import Study, StudyPoint
from gpi.tasks.pusht.adapter import WORKSPACE
from gpi.tasks.pusht.config import PUSHT_PRESETS, PushTConfig
from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS

__all__ = ["PUSHT_STUDIES", "STUDY_PRESETS", "pusht_study", "demo_subsets"]

# name → one line for `gpi study --help`
PUSHT_STUDIES = {
    "horizon": "action horizon H in {1, 2, 4, 8, 16}",
    "k-frame": "K in {1, 3, 5, 10} x {relative, absolute, relative-action} states",
    "demos": "random subsets of the human demos (10 … 206, five per size) x frame, "
    "then human + generated sets (--generated) x frame",
    "noise": "constant query noise sigma in {0 … 0.2}: score and trajectory diversity",
    "lambdas": "lambda1 in {0, 0.5, 1, 1.5, 2} x lambda2 in {0, 0.5, 1, 1.5, 1.9}",
    "subsample": "fraction of demos visible per query in {0.25, 0.5, 0.75, 1}",
}
STUDY_PRESETS = ("tuned", "paper")  # every study runs from both
VARIANT_EPISODES = 50  # per point of an authors' variant
# the authors' units: every coordinate min-max scaled to [-1, 1] (512 px -> 2, the
# angle's [0, 2π) -> 2), so σ = 1 is 256 px on positions and π rad on the angle
AUTHORS_NOISE_SCALE = [WORKSPACE / 2] * 4 + [float(np.pi)]
FRAME_SERIES = {"object": "relative", "world": "absolute", "relative-action": "relative-action"}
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
    if preset not in PUSHT_PRESETS or preset == "latent":
        raise ValueError(f"preset: expected one of {STUDY_PRESETS} (or default), got {preset!r}")
    variant = min(VARIANT_EPISODES, episodes)
    grid = _Grid(name, preset, base, data, episodes, start, seeds, generated, variant)
    return _BUILDERS[name](grid)


def _canonical(spec: dict) -> dict:
    """A spec with its config written out in full (files from before a field was added
    hold the same evaluation: the new field's default is the old behaviour)."""
    if "config" not in spec:
        return spec
    return {**spec, "config": PushTConfig.from_dict(spec["config"]).to_dict()}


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
    variant_episodes: int  # per point of an authors' variant

    @property
    def variant_seeds(self) -> tuple[int, int]:
        return (self.start, self.start + self.variant_episodes)

    def variant(self, label, x, series, changes) -> StudyPoint:
        """A point of an authors' variant: `point` on the variant's seeds."""
        return self.point(label, x, series, changes, seeds=self.variant_seeds)

    def point(
        self,
        label,
        x,
        series,
        changes,
        spec_extra=None,
        seeds=None,
        policy_seeds=1,
        group=None,
        y=None,
    ) -> StudyPoint:
        """A point: the base preset with `changes` (keys with a leading "_" are shown,
        not configuration), evaluated on `seeds` (default: the study's)."""
        config_changes = {k: v for k, v in changes.items() if not k.startswith("_")}
        cfg: PushTConfig = self.base.replace(**config_changes)
        spec = {"config": cfg.to_dict(), "data": self.data, **(spec_extra or {})}
        shown = {k.lstrip("_"): v for k, v in changes.items()}
        seeds = self.seeds if seeds is None else seeds
        y = None if y is None else float(y)
        return StudyPoint(label, float(x), series, shown, spec, seeds, policy_seeds, group, y)

    @property
    def common(self) -> dict:
        """The Study fields every study fills the same way."""
        return {
            "name": self.name,
            "task": "pusht",
            "base": {"preset": self.preset, **self.base.to_dict()},
            "canonical": _canonical,
        }


def _horizon_study(g: _Grid) -> Study:
    hs = (1, 2, 4, 8, 16)
    pts = [g.point(f"H={h}", h, "ours", {"horizon": h}) for h in hs]
    pts += [
        g.variant(
            f"H={h},authors", h, "authors' horizon", {"horizon": h, "horizon_mode": "authors"}
        )  # fmt: skip
        for h in hs
    ]
    return Study(
        title="Action horizon",
        xlabel="action horizon H (steps per query)",
        xscale="log",
        points=pts,
        paper="Performance remains stable for horizons up to 16.",
        verdict=_stable_verdict("H", 1),
        caption='The main text\'s "Planning horizon" paragraph: the distance is updated '
        "every H steps. Ours: H − 1 steps follow the same K demos' flows after each query. "
        f"The authors' code ({g.variant_episodes} episodes per point): the single nearest "
        "demo state, its demo's next H states followed (progression and attraction each "
        "step), and a followed state is never searched again in the episode.",
        **g.common,
    )


def _k_frame_study(g: _Grid) -> Study:
    pts = [
        g.point(f"K={k},{frame}", k, frame, {"k": k, "frame": frame})
        for frame in ("relative", "absolute")
        for k in (1, 3, 5, 10)
    ]
    pts += [
        g.variant(
            f"K={k},relative-action", k, "relative-action", {"k": k, "frame": "relative-action"}
        )  # fmt: skip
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
        caption="relative: the agent in the block frame, for the distance and the actions "
        "(the paper's text); absolute: world coordinates; relative-action (the authors' "
        f"code, {g.variant_episodes} episodes per point): the distance on the world state, "
        "only the actions in the block frame.",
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
    for frame in ("relative", "absolute"):  # series say the paper's frame names
        pts += _generated_points(g.point, g.generated, int(lengths.sum()), frame)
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
        "pusht, tuned preset), added to all 206 human demos, in both frames; each set's "
        "last file at a quarter, half and all of its episodes.",
        **g.common,
    )


def _noise_study(g: _Grid) -> Study:
    n_init = 10 if g.episodes >= 80 else max(1, g.episodes // NOISE_POLICY_SEEDS)
    # the variant: the same number of episodes per point as every variant, over 10 seeds
    v_seeds = max(2, min(10, g.variant_episodes))
    v_init = max(1, g.variant_episodes // v_seeds)
    pts = [
        g.point(
            f"sigma={s:g}",
            s,
            "ours (agent)",
            {"noise_start": s, "noise_end": s},
            seeds=(g.start, g.start + n_init),
            policy_seeds=NOISE_POLICY_SEEDS,
        )
        for s in NOISE_SIGMAS
    ]
    pts += [
        g.point(
            f"sigma={s:g},authors",
            s,
            "authors' units (every coordinate)",
            {
                "noise_start": s,
                "noise_end": s,
                "noise_on": "state",
                "noise_scale": AUTHORS_NOISE_SCALE,
            },  # fmt: skip
            seeds=(g.start, g.start + v_init),
            policy_seeds=v_seeds,
        )
        for s in NOISE_SIGMAS
    ]
    unit = g.base.gpi.runtime.noise_scale
    return Study(
        title="Query noise: score and diversity",
        xlabel="noise σ (constant)",
        xscale="symlog",
        points=pts,
        metrics=("pc_success", "avg_max_reward", "diversity_px"),
        diversity=True,
        paper="Larger noise increases trajectory diversity but degrades performance.",
        verdict=_noise_verdict,
        caption=f"Ours: constant Gaussian noise on the agent coordinates of each query, σ in "
        f"units of {unit:g} px (the preset's); {n_init} initial states × "
        f"{NOISE_POLICY_SEEDS} policy seeds. The authors' units: on all five state "
        f"coordinates, σ = 1 is 256 px and π rad; {v_init} initial states × {v_seeds} "
        "policy seeds. Diversity: for each initial state, the mean over pairs of its "
        "rollouts of the mean distance (px) between their agent paths, each resampled to "
        "100 points by arc length (episodes end at success, so lengths differ); then the "
        "mean over initial states (bootstrap 95% interval).",
        **g.common,
    )


def _lambdas_study(g: _Grid) -> Study:
    pts = [
        g.point(f"l1={a:g},l2={b:g}", a, f"λ2={b:g}", {"lambda1": a, "lambda2": b}, y=b)
        for b in (0.0, 0.5, 1.0, 1.5, 1.9)
        for a in (0.0, 0.5, 1.0, 1.5, 2.0)
    ]
    return Study(
        title="Progression λ1 × attraction λ2",
        xlabel="progression weight λ1",
        ylabel="attraction weight λ2",
        figure="heatmap",
        mark_x=(0.0, "degenerate: no progression"),
        points=pts,
        paper="Scores stay consistently high across a wide range of weightings.",
        verdict=_lambdas_verdict,
        caption="λ2 < 2 keeps the attraction stable (it removes λ2 of the gap per step). "
        "λ1 = 0 is the degenerate column: without progression the policy only returns to "
        "the demos and never moves along them.",
        **g.common,
    )


def _subsample_study(g: _Grid) -> Study:
    pts = [
        g.point(f"subsample={f:g}", f, "ours (demos, per query)", {"subsample": f})
        for f in (0.25, 0.5, 0.75, 1.0)
    ]
    pts += [
        g.variant(
            f"subsample={f:g},authors",
            f,
            "authors' (states, once per episode)",
            {"subsample": f, "subsample_mode": "states-per-episode"},
        )  # fmt: skip
        for f in (0.25, 0.5, 0.75)
    ]
    return Study(
        title="Demonstrations visible per query (random subsampling)",
        xlabel="fraction of demonstrations visible",
        points=pts,
        paper="Randomly subsampling the demonstrations at each inference can improve "
        "performance (one sentence; no figure).",
        verdict=_subsample_verdict,
        caption="Ours: each query sees a fresh random subset of the demonstrations (a mask). "
        f"The authors' code ({g.variant_episodes} episodes per point): one random fraction "
        "of the demo states, drawn once when the episode starts.",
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
    episodes; one series per set and frame, named by its files."""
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
                    f"generated,{names.replace(' + ', '+')},episodes={head_eps + n},{frame}",
                    n_human_states + head_states + int(last[:n].sum()),
                    f"human + {names}, {frame}",
                    {"frame": frame, "_generated": names, "_generated_episodes": head_eps + n},
                    {"extra_demos": list(files), "extra_episodes": head_eps + n},
                )
            )
    return pts


# -- verdicts: the paper's claim as a check on our summary, on one metric -----------------
# Written before the runs they judge; the same check on success and on average max
# reward (in reward points × 100, so that "15 points" means the same on both).
def _scale(metric: str) -> float:
    return 100.0 if metric == "avg_max_reward" else 1.0


def _v(r: dict, metric: str) -> float:
    return float(r[metric]) * _scale(metric)


def _ci(r: dict, metric: str) -> tuple[float, float]:
    lo, hi = r[f"{metric}_ci95"]
    return lo * _scale(metric), hi * _scale(metric)


def _fmt(metric: str, v: float) -> str:
    return f"{v:.0f}%" if metric == "pc_success" else f"{v / 100:.3f}"


def _overlap(a, b) -> bool:
    return a[0] <= b[1] and b[0] <= a[1]


def _rows(summary, series=None):
    return [r for r in summary["points"] if series is None or r["series"] == series]


def _series(summary) -> list[str]:
    """The series in the order of the points: the first is ours, the rest variants."""
    return list(dict.fromkeys(r["series"] for r in summary["points"]))


def _variants(summary, metric: str, var: str, skip=()) -> str:
    """One clause per variant series: its first and last point."""
    parts = []
    for name in _series(summary)[1:]:
        if name in skip:
            continue
        rows = sorted(_rows(summary, name), key=lambda r: r["x"])
        if rows:
            a, b = rows[0], rows[-1]
            parts.append(
                f"{name}: {_fmt(metric, _v(a, metric))} at {var}={a['x']:g} → "
                f"{_fmt(metric, _v(b, metric))} at {var}={b['x']:g}"
            )
    return "".join(f"; {p}" for p in parts)


def _stable_verdict(var: str, ref: float):
    def verdict(summary, metric="pc_success"):
        rows = _rows(summary, _series(summary)[0])
        base = next(r for r in rows if r["x"] == ref)
        inside = [r for r in rows if _overlap(_ci(r, metric), _ci(base, metric))]
        lo = min(rows, key=lambda r: _v(r, metric))
        hi = max(rows, key=lambda r: _v(r, metric))
        ours = (
            f"{_fmt(metric, _v(lo, metric))} ({lo['point']}) to {_fmt(metric, _v(hi, metric))} "
            f"({hi['point']}); {len(inside)} of {len(rows)} intervals overlap {var}={ref:g}'s"
        )
        return len(inside) == len(rows), ours + _variants(summary, metric, var)

    return verdict


def _k_frame_verdict(summary, metric="pc_success"):
    """Agree: within each frame every K's interval overlaps the best K's, and relative
    is higher than absolute by a little (mean gap in [0, 15) points: 'slightly')."""
    parts, flat = [], True
    means = {}
    for frame in ("relative", "absolute", "relative-action"):
        rows = _rows(summary, frame)
        if not rows:
            continue
        best = max(rows, key=lambda r: _v(r, metric))
        inside = sum(_overlap(_ci(r, metric), _ci(best, metric)) for r in rows)
        if frame != "relative-action":  # the variant is reported, not judged
            flat &= inside == len(rows)
        means[frame] = float(np.mean([_v(r, metric) for r in rows]))
        parts.append(
            f"{frame}: {_fmt(metric, min(_v(r, metric) for r in rows))}–"
            f"{_fmt(metric, _v(best, metric))} over K ({inside}/{len(rows)} intervals overlap "
            "the best)"
        )
    gap = means.get("relative", np.nan) - means.get("absolute", np.nan)
    slight = bool(0 <= gap < 15)
    parts.append(
        f"mean relative {_fmt(metric, means.get('relative', np.nan))} vs absolute "
        f"{_fmt(metric, means.get('absolute', np.nan))} (gap {gap:.1f} points"
        + ("" if slight else ", not 'slightly higher'") + ")"
    )  # fmt: skip
    return bool(flat and slight), "; ".join(parts)


def _demos_verdict(summary, metric="pc_success"):
    """Agree: the mean over subsets rises from the smallest to the largest human set in
    both frames (what the generated points do is said beside it)."""
    groups = summary["groups"]
    parts, rises = [], True
    for frame in ("relative", "absolute"):
        g = sorted((x for x in groups if x["series"] == f"human, {frame}"), key=lambda x: x["x"])
        if len(g) < 2:
            continue
        first, last = (
            g[0][f"{metric}_mean"] * _scale(metric),
            g[-1][f"{metric}_mean"] * _scale(metric),
        )
        rises &= last > first
        parts.append(
            f"human {frame}: {_fmt(metric, first)} at {g[0]['x']:,.0f} states → "
            f"{_fmt(metric, last)} at {g[-1]['x']:,.0f}"
        )
    for frame in ("relative", "absolute"):
        gen = [r for r in _rows(summary) if r["series"].startswith("human + ")]
        gen = [r for r in gen if r["series"].endswith(f", {frame}")]
        if not gen:
            continue
        best = max(gen, key=lambda r: _v(r, metric))
        last = max(gen, key=lambda r: r["x"])
        low = min(gen, key=lambda r: _v(r, metric))
        parts.append(
            f"human + generated, {frame}: {_fmt(metric, _v(low, metric))}–"
            f"{_fmt(metric, _v(best, metric))} from {min(r['n_demo_states'] for r in gen):,} to "
            f"{last['n_demo_states']:,} states, best at {best['n_demo_states']:,}"
        )
    return rises, "; ".join(parts)


def _noise_verdict(summary, metric="pc_success"):
    """Agree: diversity grows with σ (Spearman > 0.5) and the metric is lower at the
    largest σ than without noise."""
    rows = sorted(_rows(summary, _series(summary)[0]), key=lambda r: r["x"])
    div = [r["diversity_px"] for r in rows]
    rho = _spearman([r["x"] for r in rows], div)
    drop = _v(rows[-1], metric) < _v(rows[0], metric)
    ours = (
        f"diversity {div[0]:.1f} px at σ={rows[0]['x']:g} → {div[-1]:.1f} px at "
        f"σ={rows[-1]['x']:g} (Spearman {rho:.2f}); {_fmt(metric, _v(rows[0], metric))} → "
        f"{_fmt(metric, _v(rows[-1], metric))}"
    )
    for name in _series(summary)[1:]:
        v = sorted(_rows(summary, name), key=lambda r: r["x"])
        ours += (
            f"; {name}: diversity {v[0]['diversity_px']:.1f} → {v[-1]['diversity_px']:.1f} px, "
            f"{_fmt(metric, _v(v[0], metric))} → {_fmt(metric, _v(v[-1], metric))}"
        )
    return bool(rho > 0.5 and drop), ours


def _lambdas_verdict(summary, metric="pc_success"):
    """Agree: at least half of the 25 weightings overlap the best one's interval."""
    rows = _rows(summary)
    best = max(rows, key=lambda r: _v(r, metric))
    near = [r for r in rows if _overlap(_ci(r, metric), _ci(best, metric))]
    worst = min(rows, key=lambda r: _v(r, metric))
    live = [r for r in rows if r["x"] > 0]
    near_live = [r for r in near if r["x"] > 0]
    ours = (
        f"{len(near)} of {len(rows)} weightings are within the best's interval "
        f"({len(near_live)} of the {len(live)} with λ1 > 0; best "
        f"{_fmt(metric, _v(best, metric))} at {best['point']}, worst "
        f"{_fmt(metric, _v(worst, metric))} at {worst['point']})"
    )
    return len(near) >= len(rows) / 2, ours


def _subsample_verdict(summary, metric="pc_success"):
    """Agree: a fraction below 1 whose interval lies above all demos' (overlapping:
    inconclusive; none better: disagree)."""
    rows = sorted(_rows(summary, _series(summary)[0]), key=lambda r: r["x"])
    full = next(r for r in rows if r["x"] == 1.0)
    best = max(rows, key=lambda r: (_v(r, metric), r["x"] == 1.0))  # a tie: all demos
    ours = (
        f"all demos {_fmt(metric, _v(full, metric))}; best {_fmt(metric, _v(best, metric))} "
        f"at {best['point']}"
    )
    for name in _series(summary)[1:]:
        v = max(_rows(summary, name), key=lambda r: _v(r, metric))
        ours += f"; {name}: best {_fmt(metric, _v(v, metric))} at {v['point']}"
    if best["x"] == 1.0:
        return False, ours + " (no fraction improves on all demos)"
    if _overlap(_ci(best, metric), _ci(full, metric)):
        return None, ours + " (within the interval of all demos: not shown either way)"
    return True, ours


def _spearman(x, y) -> float:
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    if rx.std() == 0 or ry.std() == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])
