"""The evaluation harness every task reuses: episodes in parallel, results.json.

A task provides an *episode runner*: a class built from a JSON-ready `spec`
in each worker process, with `run_batch(jobs, max_steps)` playing episodes
[(seed, policy_seed, video_path), …] on its vector env (`spec["envs"]` envs
stepped together, one batched policy call per step) and returning
{"episodes": [{max_reward, success, steps}, …], "call_us", "per_query_us",
"step_us"}, and `describe()` returning the policy's full configuration.
Episodes are independent (the env is reset from its seed, the policy's
stream from (policy_seed, seed)), so results do not depend on the number of
workers, of envs per worker, or their scheduling.
"""

from __future__ import annotations

import importlib
import os
import time
from concurrent.futures import ProcessPoolExecutor
from importlib import metadata
from pathlib import Path

import numpy as np

from gpi.eval.stats import bootstrap_mean_ci, wilson_ci

__all__ = ["evaluate", "episode_stream_seed", "summarise", "format_summary", "RUNNERS"]

RUNNERS = {"pusht": "gpi.tasks.pusht:PushTEpisodeRunner"}

_worker_runner = None


def episode_stream_seed(policy_seed: int, env_seed: int) -> int:
    """The policy's random stream for one episode, from (policy seed, env seed)."""
    return int(np.random.SeedSequence([int(policy_seed), int(env_seed)]).generate_state(1)[0])


def _runner_class(task: str):
    if task not in RUNNERS:
        raise ValueError(f"task: expected one of {sorted(RUNNERS)}, got {task!r}")
    module, name = RUNNERS[task].split(":")
    return getattr(importlib.import_module(module), name)


def _init_worker(task: str, spec: dict) -> None:
    global _worker_runner
    _worker_runner = _runner_class(task)(spec)


def _run_chunk(chunk: tuple[list, int]) -> dict:
    jobs, max_steps = chunk
    out = _worker_runner.run_batch([(s, p, v) for s, p, v in jobs], max_steps)
    out["episodes"] = [
        {"seed": s, "policy_seed": p, **e} for (s, p, _), e in zip(jobs, out["episodes"])
    ]
    return out


def _versions(task: str) -> dict:
    names = {
        "pusht": ("gym-pusht", "gymnasium", "pymunk"),
        "adroit": ("gymnasium-robotics", "mujoco", "gymnasium"),
    }.get(task, ())
    out = {}
    for dist in ("gpi-imitation", "numpy", *names):
        key = dist.replace("-", "_").replace("gpi_imitation", "gpi")
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = None
    return out


def summarise(per_episode: list[dict]) -> dict:
    """avg_max_reward and pc_success with their 95% intervals."""
    rewards = [e["max_reward"] for e in per_episode]
    succ = sum(bool(e["success"]) for e in per_episode)
    n = len(per_episode)
    lo, hi = wilson_ci(succ, n)
    return {
        "n_episodes": n,
        "avg_max_reward": float(np.mean(rewards)),
        "avg_max_reward_ci95": bootstrap_mean_ci(rewards),
        "pc_success": 100.0 * succ / n,
        "pc_success_ci95": [100.0 * lo, 100.0 * hi],
    }


def evaluate(
    task: str,
    spec: dict,
    seeds: tuple[int, int],
    policy_seeds: int = 1,
    max_steps: int = 300,
    protocol: str = "custom",
    workers: int | None = None,
    video_dir: str | Path | None = None,
    progress: bool = True,
    envs: int = 1,
) -> dict:
    """Run every (env seed, policy seed) episode and return the results dict (protocols.md).

    `envs`: environments per worker stepped together (a vector env, one
    batched policy call per step); the latency is then per batched call, with
    `batch_size` and `per_query_p50` beside it.
    """
    t0 = time.perf_counter()
    a, b = seeds
    jobs = []
    for s in range(a, b):
        for p in range(policy_seeds):
            video = None
            if video_dir is not None:
                video = str(Path(video_dir) / f"seed{s}_policy{p}.mp4")
            jobs.append((s, p, video))
    if envs < 1:
        raise ValueError(f"envs: expected >= 1 environments per worker, got {envs}")
    workers = max(1, min(workers or os.cpu_count() or 1, -(-len(jobs) // envs)))
    spec = {**spec, "envs": envs}
    # chunks of a few episodes per env, so that workers stay busy to the end
    size = envs * 2
    chunks = [(jobs[i : i + size], max_steps) for i in range(0, len(jobs), size)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=f"{task} {protocol}", unit="ep", leave=False)
    parts = []
    if workers == 1:
        _init_worker(task, spec)
        describe = _worker_runner.describe()
        for chunk in chunks:
            parts.append(_run_chunk(chunk))
            if bar is not None:
                bar.update(len(chunk[0]))
    else:
        describe = _runner_class(task)(spec).describe()
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(task, spec)) as ex:
            for part in ex.map(_run_chunk, chunks, chunksize=1):
                parts.append(part)
                if bar is not None:
                    bar.update(len(part["episodes"]))
    if bar is not None:
        bar.close()
    results = sorted(
        (e for part in parts for e in part["episodes"]), key=lambda e: (e["seed"], e["policy_seed"])
    )

    def timings(key):
        return np.concatenate([np.asarray(part[key], float) for part in parts] or [[]])

    calls, per_query, steps = timings("call_us"), timings("per_query_us"), timings("step_us")
    out = {
        "task": task,
        "protocol": protocol,
        "seeds": [a, b],
        "policy_seeds": policy_seeds,
        "max_steps": max_steps,
        "policy": describe["policy"],
        **summarise(results),
        "per_episode": results,
        "latency_us": {
            "p50": float(np.percentile(calls, 50)) if calls.size else None,
            "p99": float(np.percentile(calls, 99)) if calls.size else None,
            "per_step_p50": float(np.percentile(steps, 50)) if steps.size else None,
            "per_query_p50": float(np.percentile(per_query, 50)) if per_query.size else None,
            "n_demo_states": describe["n_demo_states"],
            "batch_size": envs,
            "workers": workers,
        },
        "policy_bytes": describe["policy_bytes"],
        "wall_s": time.perf_counter() - t0,
        "versions": _versions(task),
    }
    return out


def format_summary(r: dict) -> str:
    """A small terminal table of one results dict."""
    lo, hi = r["avg_max_reward_ci95"]
    slo, shi = r["pc_success_ci95"]
    lat = r["latency_us"]
    rows = [
        (
            "task / protocol",
            f"{r['task']} / {r['protocol']}  seeds {r['seeds'][0]}:{r['seeds'][1]}"
            f" x {r['policy_seeds']} policy seed(s)",
        ),
        ("episodes", str(r["n_episodes"])),
        ("avg_max_reward", f"{r['avg_max_reward']:.3f}  [{lo:.3f}, {hi:.3f}]"),
        ("pc_success", f"{r['pc_success']:.1f}  [{slo:.1f}, {shi:.1f}]"),
        (
            "latency p50 / p99",
            f"{lat['p50']:.0f} / {lat['p99']:.0f} us per call ({lat['n_demo_states']} demo states)",
        ),
        ("policy bytes", f"{r['policy_bytes']:,}"),
        ("wall", f"{r['wall_s']:.1f} s"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
