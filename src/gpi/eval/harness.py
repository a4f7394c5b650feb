"""The evaluation harness every task reuses: episodes in parallel, results.json.

A task provides an *episode runner*, registered in `RUNNERS`: a class built in
each worker process from its typed run spec (`Spec`, a `gpi.eval.episodes.RunSpec`:
given as a dict or as one, checked before any work, passed JSON-ready), with
`run_batch(jobs, max_steps)` playing episodes [(seed, policy_seed, video_path), …]
(PushT: on a vector env of `envs` envs, one batched policy call per step) and
returning {"episodes": [{max_reward, success, steps, …}, …], "call_us", and
any other timing lists ("per_query_us", "step_us", maze "plan_ms")}, and
`describe()` returning {"policy": its full configuration, "n_demo_states",
"policy_bytes", optionally "task" (the name results record), "result" (extra
top-level fields), "max_steps" (used when the caller passes None)}. Optional:
`check_seeds(seeds)` (raises before any episode runs) and a static
`summary(per_episode)` (task-specific summaries). One results builder
(`gpi.eval.results`) makes every task's results.json.
Episodes are independent (the env is reset from its seed, the policy's
stream from (policy_seed, seed)), so results do not depend on the number of
workers, of envs per worker, their scheduling, or the executor that runs them:
"local" (this process, or a process pool with several workers) or "ray" (Ray
tasks, one per chunk of episodes, on a local Ray or the cluster at `address`).
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import signal
import threading
import time
from concurrent.futures import InvalidStateError, ProcessPoolExecutor
from pathlib import Path

from gpi.eval.episodes import RunSpec, episode_stream_seed
from gpi.eval.protocols import check_demo_seed_overlap
from gpi.eval.results import build_results
from gpi.eval.viz import RECORDING_SUFFIX, require_rerun
from gpi.registry import TASKS
from gpi.search.program import compiled_answers

__all__ = [
    "evaluate",
    "record_episodes",
    "episode_stream_seed",
    "format_summary",
    "check_executor",
    "check_demo_seed_overlap",
    "RUNNERS",
    "EXECUTORS",
]

# One runner per task, "module:Class", imported in each worker: the registered tasks'
# (`gpi.registry.TASKS`) and "env", any Gymnasium env through a declared policy file.
RUNNERS = {
    **{name: t.runner for name, t in TASKS.items()},
    "env": "gpi.eval.gym_env:DeclaredEpisodeRunner",
}

_worker_runner = None


def _runner_class(task: str):
    if task not in RUNNERS:
        raise ValueError(f"task: expected one of {sorted(RUNNERS)}, got {task!r}")
    module, name = RUNNERS[task].split(":")
    return getattr(importlib.import_module(module), name)


def _spec_of(cls, spec):
    """`spec` (a dict or a RunSpec) as the runner's own run spec, checked."""
    return getattr(cls, "Spec", RunSpec).of(spec)


def _init_worker(task: str, spec: dict) -> None:
    global _worker_runner
    # a signal to the whole group (Ctrl-C, systemd, slurm) is the parent's to report:
    # a worker ends quietly on SIGTERM and leaves SIGINT to the parent
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _worker_runner = _runner_class(task)(spec)


def _run_chunk(chunk: tuple[list, int]) -> dict:
    jobs, max_steps = chunk
    out = _worker_runner.run_batch([(s, p, v) for s, p, v in jobs], max_steps)
    out["episodes"] = [
        {"seed": s, "policy_seed": p, **e} for (s, p, _), e in zip(jobs, out["episodes"])
    ]
    return out


# an evaluation's episodes are the compiled kernels' on every machine
@compiled_answers()
def evaluate(
    task: str,
    spec: dict | RunSpec,
    seeds: tuple[int, int],
    policy_seeds: int = 1,
    max_steps: int | None = 300,
    protocol: str = "custom",
    workers: int | None = None,
    video_dir: str | Path | None = None,
    progress: bool = True,
    envs: int = 1,
    n_videos: int | None = None,
    artifacts: list | None = None,
    executor: str = "local",
    address: str | None = None,
) -> dict:
    """Run every (env seed, policy seed) episode and return the results dict (protocols.md).

    `envs`: environments per worker stepped together (a vector env, one
    batched policy call per step); the latency is then per batched call, with
    `batch_size` and `per_query_p50` beside it. `video_dir`: a video path for the
    first `n_videos` episodes (None: all). `artifacts`: a list that receives what
    runners return beside the results (keys starting with "_", e.g. traces).
    `executor`: "local" (this process with one worker, else a process pool of
    `workers`) or "ray" (Ray tasks; a local Ray of `workers` CPUs, or the running
    cluster at `address`, whose CPUs set how many run at once).
    """
    check_executor(executor, address)
    t0 = time.perf_counter()
    a, b = seeds
    if b <= a:
        raise ValueError(f"seeds: empty range {a}:{b}")
    jobs = []
    for s in range(a, b):
        for p in range(policy_seeds):
            video = None
            if video_dir is not None and (n_videos is None or len(jobs) < n_videos):
                video = str(Path(video_dir) / f"seed{s}_policy{p}.mp4")
            jobs.append((s, p, video))
    if envs < 1:
        raise ValueError(f"envs: expected >= 1 environments per worker, got {envs}")
    cls = _runner_class(task)
    n_workers = max(1, min(workers or os.cpu_count() or 1, -(-len(jobs) // envs)))
    # the task's typed run spec (every field checked here), JSON-ready for the workers
    spec = _spec_of(cls, spec).replace(envs=envs).to_dict()
    runner = cls(spec)  # in this process: the description, and checks before any worker
    if hasattr(runner, "check_seeds"):
        runner.check_seeds(seeds)
    describe = runner.describe()
    if max_steps is None:
        max_steps = describe.get("max_steps")
    # chunks of a few episodes per env, so that workers stay busy to the end
    size = envs * 2
    chunks = [(jobs[i : i + size], max_steps) for i in range(0, len(jobs), size)]
    bar = None
    if progress:  # after the runner is built (it may show its own bar: demo generation)
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=f"{task} {protocol}", unit="ep", leave=False)
    if executor == "ray":
        run_chunks = functools.partial(_ray_tasks, address=address)
    else:
        run_chunks = EXECUTORS["inline" if n_workers == 1 else "process"]
    parts = run_chunks(task, spec, chunks, n_workers, bar, runner)
    if bar is not None:
        bar.close()
    results = sorted(
        (e for part in parts for e in part["episodes"]), key=lambda e: (e["seed"], e["policy_seed"])
    )
    # keys starting with "_" are a runner's artifacts (traces, video paths), not results
    for e in results:
        private = {k: e.pop(k) for k in [k for k in e if k.startswith("_")]}
        if artifacts is not None and private:
            artifacts.append({"seed": e["seed"], "policy_seed": e["policy_seed"], **private})
    timings: dict[str, list] = {}
    for part in parts:
        for key, values in part.items():
            if key != "episodes":
                timings.setdefault(key, []).extend(values)
    summary = getattr(cls, "summary", None)
    return build_results(
        task=describe.get("task", task),
        protocol=protocol,
        seeds=seeds,
        policy_seeds=policy_seeds,
        max_steps=max_steps,
        describe=describe,
        per_episode=results,
        timings=timings,
        wall_s=time.perf_counter() - t0,
        batch_size=envs,
        workers=n_workers,
        executor=executor,
        extra_summary=summary(results) if summary is not None else None,
    )


@compiled_answers()
def record_episodes(
    task: str,
    spec: dict | RunSpec,
    episodes: list[tuple[int, int]],
    out_dir: str | Path,
    max_steps: int | None = None,
) -> list[str]:
    """Play `episodes` [(env seed, policy seed), …] again in this process, one env,
    each into a Rerun recording in `out_dir` (`gpi.eval.viz`; named as videos are:
    the task's prefix, seed, policy seed, success or fail). Episodes are
    deterministic from their seeds, so each is the episode an evaluation scored.
    Returns the recordings' paths in the order of `episodes`."""
    require_rerun()  # before the runner is built
    cls = _runner_class(task)
    spec = _spec_of(cls, spec).replace(envs=1)
    if hasattr(spec, "render"):  # the tasks whose frames are rendered only on request
        spec = spec.replace(render=True)
    runner = cls(spec.to_dict())
    if max_steps is None:
        max_steps = runner.describe().get("max_steps")
    jobs = [
        (int(s), int(p), str(Path(out_dir) / f"seed{s}_policy{p}{RECORDING_SUFFIX}"))
        for s, p in episodes
    ]
    out = runner.run_batch(jobs, max_steps)
    return [e["_recording"] for e in out["episodes"]]


def _in_process(task, spec, chunks, n_workers, bar, runner):
    """Executor: every chunk in this process, on the runner already built."""
    global _worker_runner
    _worker_runner = runner
    parts = []
    for chunk in chunks:
        parts.append(_run_chunk(chunk))
        if bar is not None:
            bar.update(len(chunk[0]))
    return parts


def _process_pool(task, spec, chunks, n_workers, bar, runner):
    """Executor: a local process pool, one runner per worker built from the spec."""
    parts = []
    ex = ProcessPoolExecutor(n_workers, initializer=_init_worker, initargs=(task, spec))
    try:
        for part in ex.map(_run_chunk, chunks, chunksize=1):
            parts.append(part)
            if bar is not None:
                bar.update(len(part["episodes"]))
    except BaseException:
        # interrupted or failed: stop the workers now rather than wait for their chunks;
        # the pool's own thread then trips on the futures map() cancelled (CPython's
        # InvalidStateError, a traceback with nothing to say): it is muted
        hook = threading.excepthook
        threading.excepthook = lambda a: None if a.exc_type is InvalidStateError else hook(a)
        for proc in list((getattr(ex, "_processes", None) or {}).values()):
            proc.terminate()
        # the pool's thread, seeing its workers gone, closes its wake-up pipe; CPython's
        # exit hook writes to that pipe unlocked, and in the race it is closed between
        # the check and the write (EBADF, a traceback as Python exits): the thread ends
        # first (shutdown forgets it: taken before)
        manager = getattr(ex, "_executor_manager_thread", None)
        ex.shutdown(wait=False)  # (cancel_futures races the pool thread: a traceback)
        if manager is not None:
            manager.join(timeout=30)
        raise
    ex.shutdown()
    return parts


def _cached_runner(task: str, spec_json: str):
    """The runner of (task, spec) in this worker process, built at its first chunk: Ray
    reuses worker processes for tasks, so each builds the policy once."""
    global _worker_runner, _worker_key
    if _worker_key != (task, spec_json):
        _worker_runner, _worker_key = _runner_class(task)(json.loads(spec_json)), (task, spec_json)
    return _worker_runner


_worker_key = None


def _ray_chunk(task: str, spec_json: str, chunk: tuple[list, int]) -> dict:
    _cached_runner(task, spec_json)
    return _run_chunk(chunk)


def _ray_tasks(task, spec, chunks, n_workers, bar, runner, address=None):
    """Executor: one Ray task (1 CPU) per chunk, all submitted at once; Ray runs as
    many as there are CPUs. A local Ray of `n_workers` CPUs unless Ray is already
    initialised or `address` names a running cluster (its nodes need gpi installed
    and the data paths the spec names)."""
    import ray

    if not ray.is_initialized():
        opts = {"log_to_driver": False, "include_dashboard": False, "logging_level": "warning"}
        if address:
            ray.init(address=address, **opts)
        else:
            ray.init(num_cpus=n_workers, **opts)
    remote = ray.remote(num_cpus=1)(_ray_chunk)
    spec_json = json.dumps(spec, sort_keys=True)
    pending = {remote.remote(task, spec_json, chunk): i for i, chunk in enumerate(chunks)}
    parts: list = [None] * len(chunks)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            i = pending.pop(ref)
            parts[i] = ray.get(ref)
            if bar is not None:
                bar.update(len(parts[i]["episodes"]))
    return parts


# How chunks of episodes run: (task, spec, chunks, workers, progress bar, the runner
# built in this process) -> the chunks' outputs in order. `evaluate(executor=…)`
# picks "local" (inline or process) or "ray".
EXECUTORS = {"inline": _in_process, "process": _process_pool, "ray": _ray_tasks}
EXECUTOR_NAMES = ("local", "ray")


def check_executor(executor: str, address: str | None = None) -> None:
    """Name the problem before any episode runs: an unknown executor, an address
    without Ray, or Ray not installed."""
    if executor not in EXECUTOR_NAMES:
        raise ValueError(f"executor: expected one of {EXECUTOR_NAMES}, got {executor!r}")
    if address and executor != "ray":
        raise ValueError("address: only with the ray executor (--executor ray)")
    if executor == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError("executor ray: needs ray; pip install 'gpi-imitation[ray]'")
        if address:
            probe_ray_address(address)


RAY_CONNECT_TIMEOUT_S = 5.0


def probe_ray_address(address: str, timeout: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """A ConnectionError, within `timeout`, when nothing listens at a Ray address
    (`host:port` or `ray://host:port`; "auto" is Ray's own lookup): `ray.init` would
    wait past a minute, or say something about tokens."""
    import socket

    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--address {address}: expected host:port (or ray://host:port)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise ConnectionError(
            f"--address {address}: nothing answered at {host}:{port} within {timeout:g} s "
            f"({exc.strerror or exc}); is a Ray head running there (`ray start --head`)?"
        ) from None


def format_summary(r: dict) -> str:
    """A small terminal table of one results dict (any task)."""
    lat = r["latency_us"]
    rows = [
        (
            "task / protocol",
            f"{r['task']} / {r['protocol']}  seeds {r['seeds'][0]}:{r['seeds'][1]}"
            f" x {r['policy_seeds']} policy seed(s)",
        ),
        ("episodes", str(r["n_episodes"])),
    ]
    if r.get("avg_max_reward") is not None:
        lo, hi = r["avg_max_reward_ci95"]
        rows.append(("avg_max_reward", f"{r['avg_max_reward']:.3f}  [{lo:.3f}, {hi:.3f}]"))
    for key in [k for k in r if k.startswith("pc_success") and not k.endswith("_ci95")]:
        lo, hi = r[f"{key}_ci95"]
        rows.append((key, f"{r[key]:.1f}  [{lo:.1f}, {hi:.1f}]"))
    if lat.get("p50") is not None:
        rows.append(
            (
                "latency p50 / p99",
                f"{lat['p50']:.0f} / {lat['p99']:.0f} us per call "
                f"({lat['n_demo_states']} demo states)",
            )
        )
    for key, v in r.items():  # other timings a runner kept (maze: plan_ms)
        if isinstance(v, dict) and set(v) == {"p50", "p99"} and v["p50"] is not None:
            rows.append((f"{key} p50 / p99", f"{v['p50']:.3g} / {v['p99']:.3g}"))
    if r.get("policy_bytes") is not None:
        rows.append(("policy bytes", f"{r['policy_bytes']:,}"))
    rows.append(("wall", f"{r['wall_s']:.1f} s"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
