"""The one results builder: every `gpi eval TASK` writes this schema (protocols.md)."""

from __future__ import annotations

from importlib import metadata

import numpy as np

from gpi.eval.stats import bootstrap_mean_ci, wilson_ci

__all__ = ["build_results", "summarise", "versions"]

# the packages whose versions a task's results record, beside gpi and numpy
_TASK_PACKAGES = {
    "pusht": ("gym-pusht", "gymnasium", "pymunk"),
    "adroit": ("gymnasium-robotics", "mujoco", "gymnasium"),
    "maze": ("gymnasium-robotics", "mujoco", "gymnasium"),
}


def versions(task: str) -> dict:
    """Versions of gpi, numpy and the task's simulator packages (None: not installed)."""
    out = {}
    for dist in ("gpi-imitation", "numpy", *_TASK_PACKAGES.get(task.split("-")[0], ())):
        key = dist.replace("-", "_").replace("gpi_imitation", "gpi")
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = None
    return out


def summarise(per_episode: list[dict]) -> dict:
    """pc_success (Wilson interval), avg_max_reward (bootstrap) where episodes have a
    reward (else None), and pc_<name> for every other boolean `success_<rule>` key."""
    n = len(per_episode)
    rewards = [e.get("max_reward") for e in per_episode]
    has_reward = n > 0 and all(r is not None for r in rewards)
    out = {
        "n_episodes": n,
        "avg_max_reward": float(np.mean(rewards)) if has_reward else None,
        "avg_max_reward_ci95": bootstrap_mean_ci(rewards) if has_reward else None,
    }
    rules = ["success"] + sorted(
        k for k in (per_episode[0] if per_episode else {})
        if k.startswith("success_") and isinstance(per_episode[0][k], bool)
    )  # fmt: skip
    for key in rules:
        wins = sum(bool(e[key]) for e in per_episode)
        lo, hi = wilson_ci(wins, n)
        out[f"pc_{key}"] = 100.0 * wins / n
        out[f"pc_{key}_ci95"] = [100.0 * lo, 100.0 * hi]
    return out


def _percentiles(values) -> dict:
    v = np.asarray(values, float)
    if v.size == 0:
        return {"p50": None, "p99": None}
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))}


def build_results(
    *,
    task: str,
    protocol: str,
    seeds: tuple[int, int],
    policy_seeds: int,
    max_steps: int,
    describe: dict,
    per_episode: list[dict],
    timings: dict[str, list],
    wall_s: float,
    batch_size: int = 1,
    workers: int = 1,
    executor: str = "local",
    extra_summary: dict | None = None,
) -> dict:
    """The results dict: the protocol, the policy's description, the summaries, the
    per-episode rows, latency (`timings["call_us"]`: one policy call; "step_us":
    per executed step; "per_query_us": per env of a batched call) and the other
    timings the runner kept (e.g. maze `plan_ms`) as p50/p99."""
    calls = _percentiles(timings.get("call_us", []))
    steps = _percentiles(timings.get("step_us", [])) if timings.get("step_us") else calls
    per_query = timings.get("per_query_us")
    out = {
        "task": task,
        "protocol": protocol,
        "seeds": [int(seeds[0]), int(seeds[1])],
        "policy_seeds": int(policy_seeds),
        "max_steps": int(max_steps),
        **describe.get("result", {}),
        "policy": describe["policy"],
        **summarise(per_episode),
        **(extra_summary or {}),
        "per_episode": per_episode,
        "latency_us": {
            **calls,
            "per_step_p50": steps["p50"],
            "per_query_p50": _percentiles(per_query)["p50"] if per_query else None,
            "n_demo_states": describe.get("n_demo_states"),
            "batch_size": int(batch_size),
            "workers": int(workers),
            "executor": executor,
        },
        **{
            k: _percentiles(v)
            for k, v in timings.items()
            if k not in ("call_us", "step_us", "per_query_us")
        },  # fmt: skip
        "policy_bytes": describe.get("policy_bytes"),
        "wall_s": float(wall_s),
        "versions": versions(task),
    }
    return out
