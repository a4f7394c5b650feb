"""The one episode loop: B envs stepped together, any controller, every task.

A task gives an `EpisodeEnv` (reset env i to a seed, step all envs with a
batch of actions, say each env's reward, success and end, draw a frame, and
make the episode's record) and a `gpi.control.Controller`. `run_episodes`
plays a list of jobs (env seed, policy seed, artifact path or None): each env
takes the next job when its episode ends; each step is one controller call
for all envs. The artifact is an mp4 video of the env's frames, or, for a
path ending in ``.rrd``, a Rerun recording of what the policy computed at
each step (`gpi.eval.viz`: the controller's `step_record`, the observation,
the action and the frame). The controller's random stream of an episode is
`episode_stream_seed(policy seed, env seed)`, so two policy seeds give two
episodes of a stochastic controller, and nothing depends on B or on which
env slot an episode ran in.

Timing: the wall time of each controller call (observation conversion, e.g.
an encoder, included), after the first call of each batch of jobs (the
warm-up: compiled kernels, caches). `call_us`: calls in which at least one
running env queried its policy; `per_query_us`: the same per running env;
`step_us`: every call.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from gpi.control import Controller
from gpi.eval.protocols import check_demo_seed_overlap
from gpi.eval.video import write_mp4
from gpi.eval.viz import RECORDING_SUFFIX, write_recording

__all__ = [
    "EpisodeEnv",
    "EpisodeRunner",
    "EpisodeRunnerBase",
    "RunSpec",
    "DemoTaskRun",
    "EpisodeStats",
    "check_choice",
    "WatchedEnv",
    "rerun_watched",
    "episode_stream_seed",
    "run_episodes",
]


def episode_stream_seed(policy_seed: int, env_seed: int) -> int:
    """The policy's random stream for one episode, from (policy seed, env seed)."""
    return int(np.random.SeedSequence([int(policy_seed), int(env_seed)]).generate_state(1)[0])


@dataclass
class EpisodeStats:
    """What the loop measured of one episode (the env turns it into its record)."""

    steps: int = 0
    max_reward: float | None = None  # over the steps; None: the env reports no reward
    success: bool = False  # at any step (or already at reset)
    first_success_step: int | None = None  # 1-based; 0: successful at reset
    success_steps: int = 0  # steps on which the env reported success


class EpisodeEnv(Protocol):
    """The task side of the loop, for `n_envs` envs.

    `reset(i, seed)`: start env i's episode from `seed`; True if it is already
    a success (the episode then ends with 0 steps). `observations()`: the
    controller's input for all envs (its row i for env i). `step(actions,
    active)`: step the envs (actions for all of them; `active` marks those
    running an episode); returns (reward (B,) or None, success (B,), done
    (B,)), done meaning the env ended the episode. `frame(i, controller,
    action)`: env i's video frame (action: about to be taken, None at the end)
    or None where the task has no frames. `record(i, stats, recorded)`: env
    i's episode record from the loop's stats (`recorded`: the job asked for a
    video / drawing; keys starting with "_" are artifacts). `video_prefix`,
    `fps`: how its videos are named and played.
    """

    n_envs: int
    video_prefix: str
    fps: int

    def reset(self, i: int, seed: int) -> bool: ...

    def observations(self) -> Any: ...

    def step(self, actions, active: np.ndarray) -> tuple: ...

    def frame(self, i: int, controller: Controller, action) -> np.ndarray | None: ...

    def record(self, i: int, stats: EpisodeStats, recorded: bool) -> dict: ...


def run_episodes(env: EpisodeEnv, controller: Controller, jobs: list, max_steps: int) -> dict:
    """Play `jobs` [(env seed, policy seed, video path or None), …] on `env`.

    Returns {"episodes": the records in job order (the env's, then the
    controller's `episode_info`, and "_video" or "_recording" where one was written),
    "call_us", "per_query_us", "step_us", and the controller's `timings()`}.
    """
    B = env.n_envs
    pending = list(range(len(jobs)))[::-1]
    episodes: list = [None] * len(jobs)
    job_of = np.full(B, -1)
    stats: list[EpisodeStats] = [EpisodeStats() for _ in range(B)]
    frames: list = [None] * B  # per env: the video's frames or the recording's steps
    recording = [_is_recording(job[2]) for job in jobs]
    if any(recording):
        controller.record_steps(True)

    def finish(i: int) -> None:
        k = int(job_of[i])
        seed, policy_seed, video = jobs[k]
        record = env.record(i, stats[i], video is not None)
        record.update(controller.episode_info(i))
        if frames[i] and recording[k]:
            info = {"seed": int(seed), "policy_seed": int(policy_seed),
                    "success": bool(stats[i].success), "steps": int(stats[i].steps),
                    "max_reward": stats[i].max_reward}  # fmt: skip
            record["_recording"] = str(
                write_recording(_tagged(env, video, stats[i]), frames[i], info)
            )
        elif frames[i]:
            path = _tagged(env, video, stats[i])
            record["_video"] = str(write_mp4(path, frames[i], env.fps))
        episodes[k] = record
        job_of[i] = -1
        frames[i] = None

    def start(i: int) -> None:
        # the next job in env i, and its episodes that end at reset
        while pending:
            k = pending.pop()
            seed, policy_seed, video = jobs[k]
            done = env.reset(i, seed)
            controller.reset(seed=[episode_stream_seed(policy_seed, seed)], env_ids=[i])
            job_of[i], stats[i] = k, EpisodeStats()
            frames[i] = [] if video is not None else None
            controller.begin(i, _row(env.observations(), i, B))
            if not done:
                return
            stats[i].success, stats[i].first_success_step = True, 0
            finish(i)

    for i in range(B):
        start(i)
    call_us, per_query_us, step_us = [], [], []
    first = True
    while np.any(job_of >= 0):
        active = job_of >= 0
        t0 = time.perf_counter()
        obs = env.observations()
        action = controller.act(obs)
        dt = (time.perf_counter() - t0) * 1e6
        if not first:  # the first call is the warm-up
            step_us.append(dt)
            if np.any(np.asarray(controller.queried) & active):
                call_us.append(dt)
                per_query_us.append(dt / active.sum())
        first = False
        for i in np.flatnonzero(active):
            if frames[i] is not None and recording[job_of[i]]:
                frames[i].append({"frame": env.frame(int(i), controller, _row(action, i, B)),
                                  "observation": _row(obs, i, B), "action": _row(action, i, B),
                                  "gpi": controller.step_record(int(i))})  # fmt: skip
            elif frames[i] is not None:
                _append(frames[i], env.frame(int(i), controller, _row(action, i, B)))
        reward, success, done = env.step(action, active)
        for i in np.flatnonzero(active):
            if frames[i] is not None and recording[job_of[i]]:  # what the step brought
                frames[i][-1]["reward"] = None if reward is None else float(reward[i])
                frames[i][-1]["success"] = bool(success[i])
            s = stats[i]
            s.steps += 1
            if reward is not None:
                r = float(reward[i])
                s.max_reward = r if s.max_reward is None else max(s.max_reward, r)
            if success[i]:
                s.success_steps += 1
                if s.first_success_step is None:
                    s.success, s.first_success_step = True, s.steps
            if bool(done[i]) or s.steps >= max_steps:
                if frames[i] is not None and not recording[job_of[i]]:
                    _append(frames[i], env.frame(int(i), controller, None))
                finish(int(i))
                start(int(i))
    out: dict = {"episodes": episodes, "call_us": call_us, "per_query_us": per_query_us,
                 "step_us": step_us}  # fmt: skip
    out.update(controller.timings())
    return out


def _is_recording(path) -> bool:
    return path is not None and str(path).endswith(RECORDING_SUFFIX)


def _tagged(env: EpisodeEnv, path: str, stats: EpisodeStats) -> Path:
    """The artifact's file: the task's prefix, the job's name, success or fail."""
    path = Path(path)
    tag = "success" if stats.success else "fail"
    return path.with_name(f"{env.video_prefix}{path.stem}_{tag}{path.suffix or '.mp4'}")


def _row(batch, i: int, B: int):
    """Env i's row of a batch (the batch itself for one env given unbatched)."""
    if B == 1 and not (isinstance(batch, np.ndarray) and batch.ndim >= 2):
        return batch
    if isinstance(batch, dict):
        return {k: v[i] for k, v in batch.items()}
    return np.asarray(batch)[i]


def _append(frames: list, frame) -> None:
    if frame is not None:
        frames.append(frame)


class EpisodeRunner(Protocol):
    """What the evaluation harness (`gpi.eval.harness`) asks of a task's runner, built
    in each worker from its run spec (`Spec`, a `RunSpec`, or its dict): `describe()`
    (the policy's full configuration, "n_demo_states", "policy_bytes", optionally
    "task", "result", "max_steps"), `check_seeds(seeds)` (raises before any episode runs) and
    `run_batch(jobs, max_steps)` (the one episode loop's output for the jobs)."""

    Spec: ClassVar[type[RunSpec]]

    def describe(self) -> dict: ...

    def check_seeds(self, seeds: tuple[int, int]) -> None: ...

    def run_batch(self, jobs: list, max_steps: int) -> dict: ...


@dataclass(frozen=True)
class RunSpec:
    """What a runner is built from, in each worker: one frozen dataclass per task
    (`EpisodeRunnerBase.Spec`), JSON-ready (`to_dict`: it crosses to worker processes
    and Ray tasks). `of(d)` reads a dict and refuses a field the task does not know;
    lists become tuples. `envs`: the episodes one worker steps together."""

    envs: int = 1

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))
        e = self.envs
        if isinstance(e, bool) or not isinstance(e, int) or e < 1:
            raise ValueError(f"envs: expected >= 1 environments, got {e!r}")

    @classmethod
    def of(cls, spec) -> RunSpec:
        """`spec` (a dict, or a RunSpec) as this class, every field checked."""
        if isinstance(spec, cls):
            return spec
        if isinstance(spec, RunSpec):
            spec = spec.to_dict()
        if not isinstance(spec, dict):
            raise TypeError(f"run spec: expected a dict or a {cls.__name__}, got "
                            f"{type(spec).__name__}")  # fmt: skip
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(spec) - known)
        if unknown:
            raise ValueError(f"run spec: unknown field(s) {unknown} for {cls.__name__}; "
                             f"known: {sorted(known)}")  # fmt: skip
        return cls(**spec)

    def to_dict(self) -> dict:
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}

    def replace(self, **changes) -> RunSpec:
        return replace(self, **changes)


@dataclass(frozen=True)
class DemoTaskRun(RunSpec):
    """A run of a task whose policy is fitted on its demos (`gpi.cli.runs.demo_task_spec`):
    `task`; `policy`; `demos` (a file or folder; None: the task's default set) and
    `n_demos` (the first N); `config`: the task config's fields changed from its
    preset; `render`: frames for videos."""

    task: str | None = None
    policy: str = "gpi"
    demos: str | None = None
    n_demos: int | None = None
    config: dict | None = None
    render: bool = False


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def check_choice(name: str, value, allowed) -> None:
    """A run spec's field that takes one of `allowed`."""
    if value not in allowed:
        raise ValueError(f"{name}: expected one of {tuple(allowed)}, got {value!r}")


class EpisodeRunnerBase:
    """The one `run_batch` and `check_seeds` every runner shares: `run_batch` plays the
    jobs on `episode_env()` with `episode_controller()` (default: the attributes `env`
    and `controller`; built on first use where a runner overrides them) through
    `run_episodes`; `check_seeds` refuses evaluation seeds that overlap
    `demo_seeds()` (the range the demos were generated from; None: no such range).
    `Spec`: the runner's run spec (`RunSpec`); its `__init__` takes one or a dict."""

    Spec: ClassVar[type[RunSpec]] = RunSpec

    def episode_env(self) -> EpisodeEnv:
        return self.env

    def episode_controller(self) -> Controller:
        return self.controller

    def demo_seeds(self) -> tuple[int, int] | None:
        return None

    def check_seeds(self, seeds: tuple[int, int]) -> None:
        check_demo_seed_overlap(seeds, self.demo_seeds())

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        """Play `jobs` [(env seed, policy seed, artifact path or None), …] (see
        `run_episodes`)."""
        return run_episodes(self.episode_env(), self.episode_controller(), jobs, max_steps)

    def describe(self) -> dict:
        raise NotImplementedError(f"{type(self).__name__}: describe the policy it runs")


class WatchedEnv:
    """An `EpisodeEnv` that lets `watch(env, action, step)` see the wrapped env (one
    env: a task's own, e.g. robomimic's simulator `env.env` and last observation
    `env.obs`) after every step, for failure analyses: the episodes are the one
    episode loop's (`gpi.eval.episodes.run_episodes`), with the evaluation's seed rule
    and policy streams; what `watch` returns at the end (`finish(env)`) is each
    episode's artifact "_watch"."""

    def __init__(self, inner, watch, finish):
        self.inner, self.watch, self.finish = inner, watch, finish
        self.n_envs, self.video_prefix, self.fps = inner.n_envs, inner.video_prefix, inner.fps
        self._t = 0

    def reset(self, i: int, seed: int) -> bool:
        self._t = 0
        return self.inner.reset(i, seed)

    def observations(self):
        return self.inner.observations()

    def step(self, actions, active):
        out = self.inner.step(actions, active)
        # one env: its action, whether the controller answered a batch of one or the
        # observation alone
        self.watch(self.inner, np.atleast_2d(actions)[0], self._t)
        self._t += 1
        return out

    def frame(self, i, controller, action):
        return self.inner.frame(i, controller, action)

    def record(self, i, stats, recorded) -> dict:
        return {**self.inner.record(i, stats, recorded), "_watch": self.finish(self.inner)}


def rerun_watched(runner: EpisodeRunnerBase, episodes: list, max_steps: int, watch,
                  finish) -> list[dict]:  # fmt: skip
    """Play `episodes` [(seed, policy seed), …] again through the one loop, watched (see
    `WatchedEnv`); returns their records (with "_watch")."""
    env = WatchedEnv(runner.episode_env(), watch, finish)
    jobs = [(int(s), int(p), None) for s, p in episodes]
    return run_episodes(env, runner.episode_controller(), jobs, max_steps)["episodes"]
