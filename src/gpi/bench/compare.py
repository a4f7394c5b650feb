"""GPI beside its baselines, in one process and one run: `gpi bench compare`.

Rows: GPI (state, the tuned preset), kNN (the same features, metric, k and
β, pooled over states: GPI's ablation), and Diffusion Policy with DDIM-10 and
DDPM-100 sampling, at the published size (down dims 256/512/1024: latency and
memory only, it cannot be trained here, so its scores are null) and the small
size this project trains (`gpi baseline train dp`).

Latency is wall time per policy call at batch 1 after a warm-up, on the
states of the dp protocol's episodes: for GPI one `act` (it covers H steps),
for kNN one query, for DP one planning call (the full denoising of a 16-step
chunk, which covers 8 steps). `per_step_p50` divides by the steps a call
covers. Scores come from results files of the dp protocol or, with
`episodes`, from a fresh run on the first N dp seeds. Ratios are DP row / GPI
from this run's timings.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np

from gpi.baselines.diffusion import DiffusionPolicy, DPConfig, dp_observation
from gpi.bench.latency import _timeit
from gpi.data.pusht import load_pusht_lowdim
from gpi.eval.harness import evaluate
from gpi.tasks.pusht import PUSHT_PRESETS, PushTAdapter, build_pusht_policy, dp_initial_state
from gpi.tasks.pusht.baselines import build_knn_policy

__all__ = ["run_compare", "RESULTS_FILES"]

# where `make results-baselines` writes the dp-protocol scores of each row
RESULTS_FILES = {
    "gpi": "results/pusht_state_dp.json",
    "knn": "results/pusht_knn_dp.json",
    "dp-ddim10-small": "results/pusht_dp_small_ddim10_dp.json",
    "dp-ddpm100-small": "results/pusht_dp_small_ddpm100_dp.json",
}
ROWS = (
    "gpi",
    "knn",
    "dp-ddim10-paper",
    "dp-ddpm100-paper",
    "dp-ddim10-small",
    "dp-ddpm100-small",
)


def _query_states(n: int) -> np.ndarray:
    """Env states of the dp protocol's starts, for timing (the policies' own inputs)."""
    return np.stack([dp_initial_state(100000 + i % 50) for i in range(n)])


def _score(name: str, episodes: int | None, dp_checkpoint: str | None) -> dict:
    """avg_max_reward / pc_success of a row on the dp protocol (file or fresh run)."""
    none = {"avg_max_reward": None, "pc_success": None, "scored_on": None}
    if name.endswith("-paper"):
        return {**none, "scored_on": "not scored: the published size cannot be trained here"}
    if episodes is None:
        path = Path(RESULTS_FILES[name])
        if not path.exists():
            return {**none, "scored_on": f"no results file {path}"}
        r = json.loads(path.read_text())
        return {
            "avg_max_reward": r["avg_max_reward"],
            "pc_success": r["pc_success"],
            "scored_on": f"{path} ({r['protocol']}, {r['n_episodes']} episodes)",
        }

    spec = {"config": PUSHT_PRESETS["tuned"].to_dict(), "obs": "state"}
    if name == "knn":
        spec["policy"] = "knn"
    elif name.startswith("dp-"):
        if dp_checkpoint is None:
            return {**none, "scored_on": "no DP checkpoint"}
        spec.update(policy="dp", checkpoint=dp_checkpoint, sampler=name.split("-")[1])
    r = evaluate("pusht", spec, (100000, 100000 + episodes), protocol="custom", progress=False)
    return {
        "avg_max_reward": r["avg_max_reward"],
        "pc_success": r["pc_success"],
        "scored_on": f"this run: the first {episodes} dp seeds",
    }


def run_compare(
    episodes: int | None = None,
    dp_checkpoint: str | None = None,
    calls: int = 200,
    dp_calls: int = 10,
    log=print,
    sizes: tuple[str, ...] = ("paper", "small"),
) -> dict:
    """All rows and the GPI : DP ratios (see the module docstring)."""
    import torch

    torch.set_num_threads(1)  # one core each, as GPI's kernels
    states, targets = load_pusht_lowdim()
    config = PUSHT_PRESETS["tuned"]
    adapter = PushTAdapter(config.frame)
    Q = _query_states(calls)
    rows = []

    def add(name, lat, covers, nbytes, params, train_s):
        row = {
            "policy": name,
            "latency_us": {**lat, "per_step_p50": lat["p50"] / covers},
            "steps_per_call": covers,
            "policy_bytes": int(nbytes),
            "parameters": int(params),
            "train_seconds": train_s,
            **_score(name, episodes, dp_checkpoint),
        }
        rows.append(row)
        log(
            f"{name:18s} p50 {lat['p50']:>12.1f} µs  "
            f"per step {row['latency_us']['per_step_p50']:>11.1f} µs"
        )

    t0 = time.perf_counter()
    gpi = build_pusht_policy(config, states, targets)
    fit_s = time.perf_counter() - t0
    feats = adapter.features(Q)
    gpi.act(feats[0])
    add(
        "gpi",
        _timeit(gpi.act, [(f,) for f in feats]),
        config.gpi.runtime.horizon,
        gpi.nbytes,
        0,
        fit_s,
    )

    t0 = time.perf_counter()
    knn = build_knn_policy(config, states, targets)
    fit_s = time.perf_counter() - t0
    add("knn", _timeit(knn.act_batch, [(f[None],) for f in feats]), 1, knn.nbytes, 0, fit_s)

    windows = np.repeat(dp_observation(Q)[:, None], 2, axis=1)
    for size in sizes:
        for sampler in ("ddim10", "ddpm100"):
            name = f"dp-{sampler}-{size}"
            cfg = DPConfig.paper() if size == "paper" else DPConfig()
            train_s = None
            if size == "small" and dp_checkpoint is not None:
                dp = DiffusionPolicy.load(dp_checkpoint, sampler)
                meta = json.loads((Path(dp_checkpoint) / "config.json").read_text())
                train_s = meta.get("train_seconds")
            else:  # same network, random weights: the same cost per call
                dp = DiffusionPolicy.untrained(cfg, sampler)
            n = max(2, dp_calls if sampler == "ddim10" else max(2, dp_calls // 4))
            lat = _timeit(dp.plan, [(w[None],) for w in windows[:n]], warmup=1)
            add(name, lat, dp.config.action_horizon, dp.nbytes, dp.parameters, train_s)

    gpi_row = rows[0]
    ratios = {}
    for r in rows:
        if r["policy"].startswith("dp-"):
            ratios[f"{r['policy']}/gpi"] = {
                "latency_p50": r["latency_us"]["p50"] / gpi_row["latency_us"]["p50"],
                "latency_per_step_p50": r["latency_us"]["per_step_p50"]
                / gpi_row["latency_us"]["per_step_p50"],
                "policy_bytes": r["policy_bytes"] / gpi_row["policy_bytes"],
            }
    return {
        "protocol": "compare (latency: batch 1, one core each; scores: dp protocol)",
        "machine": f"{platform.platform()}, {__import__('os').cpu_count()} cores",
        "calls": {"gpi_knn": calls, "dp_ddim10": dp_calls, "dp_ddpm100": max(2, dp_calls // 4)},
        "dp_checkpoint": dp_checkpoint,
        "episodes": episodes,
        "rows": rows,
        "ratios": ratios,
    }
