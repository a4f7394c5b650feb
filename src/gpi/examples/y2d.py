"""The paper's 2D example (Figure 2): two demonstrations forming a Y.

Both demos share a stem from (0, −1) to (0, 0), then split: demo 0 bends
left to (−1, 1), demo 1 right to (1, 1). The state is the actuated
position itself, so d = d_rob (Euclidean) and actions are per-step
velocities (finite differences of the samples).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpi.io import write_json
from gpi.policy import GPIPolicy

__all__ = [
    "DEFAULT_STARTS",
    "FORK_Y",
    "classify_end",
    "rollout",
    "run_example2d",
    "y_demos",
]

FORK_Y = 0.0
# Rollout starts: both sides of the stem, beside each branch, and below the Y.
DEFAULT_STARTS = np.array(
    [
        [-0.45, -1.15],
        [0.45, -1.15],
        [-0.6, -0.4],
        [0.6, -0.4],
        [-1.3, 0.3],
        [1.3, 0.3],
        [-0.35, 0.75],
        [0.35, 0.75],
    ]
)


def _resample(points: np.ndarray, step: float) -> np.ndarray:
    """Points at (nearly) equal arclength `step` along a dense polyline."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(round(arc[-1] / step)) + 1)
    at = np.linspace(0.0, arc[-1], n)
    return np.stack([np.interp(at, arc, points[:, i]) for i in range(points.shape[1])], axis=1)


def y_demos(step: float = 0.05) -> list[np.ndarray]:
    """The two Y demonstrations as (T, 2) arrays sampled every `step` of arclength."""
    stem = np.stack([np.zeros(200), np.linspace(-1.0, FORK_Y, 200)], axis=1)
    t = np.linspace(0.0, 1.0, 400)[1:, None]
    demos = []
    for side in (-1.0, 1.0):
        # Quadratic Bezier (0,0) → control (0, 0.5) → (±1, 1): tangent-continuous at the fork.
        p0, p1, p2 = np.array([0.0, FORK_Y]), np.array([0.0, 0.5]), np.array([side, 1.0])
        branch = (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2
        demos.append(_resample(np.concatenate([stem, branch]), step))
    return demos


def rollout(policy: GPIPolicy, x0: np.ndarray, steps: int) -> np.ndarray:
    """x_{t+1} = x_t + π(x_t): the first loop a user writes. Returns (steps + 1, n)."""
    xs = np.empty((steps + 1, len(x0)))
    xs[0] = x0
    for t in range(steps):
        xs[t + 1] = xs[t] + policy.act(xs[t])
    return xs


def classify_end(policy: GPIPolicy, x: np.ndarray, tol: float) -> tuple[str, float]:
    """Where a rollout ended: ("left" | "right" | "stem" | "gap", distance to nearest demo).

    "gap" means farther than `tol` from every demo; otherwise the nearest
    demo's side, or "stem" if its nearest point is before the fork.
    """
    e = policy.explain(x)
    d = float(e["distance"][0])
    if d > tol:
        return "gap", d
    if e["point"][0][1] <= FORK_Y + 1e-9:
        return "stem", d
    return ("left" if int(e["demo"][0]) == 0 else "right"), d


def _flow_grid(policy: GPIPolicy, xlim, ylim, n: int):
    gx, gy = np.meshgrid(np.linspace(*xlim, n), np.linspace(*ylim, n))
    X = np.stack([gx.ravel(), gy.ravel()], axis=1)
    q = policy.query(X)
    return gx, gy, q.action.reshape(n, n, -1), q.distance


def _energy(policy: GPIPolicy, xlim, ylim, n: int):
    """Composed distance −(1/β) log Σ_i exp(−β d_i) over the K nearest demos (soft-min)."""
    gx, gy, _, dist = _flow_grid(policy, xlim, ylim, n)
    beta = policy.beta / policy.distance_unit_
    m = dist.min(axis=1, keepdims=True)
    soft = m[:, 0] - np.log(np.exp(-beta * (dist - m)).sum(axis=1)) / beta
    return gx, gy, soft.reshape(n, n)


def run_example2d(
    out: str | Path,
    steps: int = 120,
    k: int = 3,
    beta: float = 1.0,
    lambda1: float = 1.0,
    lambda2: float = 0.5,
    starts: np.ndarray | None = None,
    grid: int = 41,
) -> dict:
    """Write the four Figure-2 panels (PNG) and metrics.json to `out`; return the metrics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    demos = y_demos()
    starts = DEFAULT_STARTS if starts is None else np.asarray(starts, float)
    params = dict(k=k, beta=beta, lambda1=lambda1, projection="curve")
    policies = {
        "progression": GPIPolicy(lambda2=0.0, **params).fit(demos),
        "progression+attraction": GPIPolicy(lambda2=lambda2, **params).fit(demos),
    }
    singles = {
        "progression": GPIPolicy(lambda2=0.0, **params).fit(demos[:1]),
        "progression+attraction": GPIPolicy(lambda2=lambda2, **params).fit(demos[:1]),
    }
    xlim, ylim = (-1.6, 1.6), (-1.4, 1.3)
    colors = ("tab:green", "tab:blue")
    tol = policies["progression"].distance_unit_  # one demo step

    def draw_demos(ax, which=(0, 1)):
        for i in which:
            d = demos[i]
            alpha = np.linspace(0.15, 1.0, len(d))
            rgba = np.array([matplotlib.colors.to_rgba(colors[i])] * len(d))
            rgba[:, 3] = alpha
            ax.scatter(d[:, 0], d[:, 1], c=rgba, s=14, zorder=3, label=f"demo {i}")

    def frame(ax, title):
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])

    # (a) demonstrations
    fig, ax = plt.subplots(figsize=(4, 4))
    draw_demos(ax)
    ax.legend(loc="lower right", fontsize=8)
    frame(ax, "(a) demonstrations (transparency: t = 0 → 1)")
    fig.savefig(out / "a_demonstrations.png", dpi=120, bbox_inches="tight")
    plt.close(fig)

    # (b) energy landscape of the composed distance field
    pol = policies["progression+attraction"]
    gx, gy, energy = _energy(pol, xlim, ylim, 121)
    fig = plt.figure(figsize=(8, 4))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax3.plot_surface(gx, gy, energy, cmap="viridis", linewidth=0, antialiased=True)
    ax3.set_title("(b) energy: soft-min of d(x | Γ_i)", fontsize=10)
    ax3.view_init(elev=45, azim=-70)
    ax2 = fig.add_subplot(1, 2, 2)
    cs = ax2.contourf(gx, gy, energy, levels=30, cmap="viridis")
    fig.colorbar(cs, ax=ax2, shrink=0.8)
    draw_demos(ax2)
    frame(ax2, "composed distance field")
    fig.savefig(out / "b_energy_landscape.png", dpi=120, bbox_inches="tight")
    plt.close(fig)

    metrics = {"params": {**params, "lambda2": lambda2, "steps": steps}, "rollouts": {}}
    for tag, name in (("c", "progression"), ("d", "progression+attraction")):
        fig, axes = plt.subplots(1, 2, figsize=(8.5, 4.2))
        rows = []
        for ax, (label, p, which) in zip(
            axes,
            (
                ("single demo", singles[name], (0,)),
                ("composed (both demos)", policies[name], (0, 1)),
            ),
        ):
            gxs, gys, energy_p = _energy(p, xlim, ylim, 81)
            ax.contourf(gxs, gys, energy_p, levels=25, cmap="viridis", alpha=0.85)
            fx, fy, flow, _ = _flow_grid(p, xlim, ylim, grid)
            ax.streamplot(
                fx,
                fy,
                flow[..., 0],
                flow[..., 1],
                color="white",
                density=1.1,
                linewidth=0.6,
                arrowsize=0.7,
            )
            draw_demos(ax, which)
            for x0 in starts:
                path = rollout(p, x0, steps)
                ax.plot(path[:, 0], path[:, 1], color="red", lw=1.4, zorder=4)
                ax.plot(*x0, "o", color="red", ms=3.5, zorder=5)
                if which == (0, 1):
                    branch, dist = classify_end(p, path[-1], tol)
                    rows.append(
                        {
                            "start": x0.tolist(),
                            "final": path[-1].tolist(),
                            "final_distance": dist,
                            "branch": branch,
                        }
                    )
            frame(ax, label)
        formula = "u = ẋ" if name == "progression" else "u = λ1·ẋ + λ2·(x'κ − x')"
        fig.suptitle(f"({tag}) {name} flow, {formula}; rollouts in red", fontsize=10)
        fig.savefig(out / f"{tag}_flow_{name.replace('+', '_')}.png", dpi=120, bbox_inches="tight")
        plt.close(fig)
        metrics["rollouts"][name] = rows
    metrics["tolerance"] = tol
    write_json(out / "metrics.json", metrics)
    return metrics
