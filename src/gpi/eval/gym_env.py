"""Any Gymnasium env in the one episode loop, and the runner of `gpi eval env:ENV_ID`.

`GymEpisodeEnv` is the `gpi.eval.episodes.EpisodeEnv` of B copies of one Gymnasium
env stepped together: a `SyncVectorEnv` without autoreset, each env reset alone to
its episode's seed (`reset_options(seed)`: extra options for `reset`, e.g. PushT's
Diffusion Policy initial state; None: `reset(seed=s)`). Success is the declaration's
(`gpi.spec.SuccessDecl`: an info key, a reward threshold, or `terminated`); an
episode ends when the env terminates or truncates, or at the step limit.

`DeclaredEpisodeRunner` plays a policy file of a declared task (`gpi fit --data D
--spec S`) on the env its declaration names (or `env_id`), with the protocols of
the task registered for that env (`gpi.registry.TASKS`): their seeds and reset rules.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gpi.declared import DeclaredAdapter, fit_declared, load
from gpi.eval.episodes import EpisodeRunnerBase, EpisodeStats, RunSpec, check_choice
from gpi.eval.protocols import Protocol
from gpi.registry import TASKS, task_for_env
from gpi.spec import SuccessDecl, TaskSpec

__all__ = ["GymEpisodeEnv", "DeclaredEpisodeRunner", "EnvRun", "make_gym_env"]


def make_gym_env(env_id: str, package: str | None = None, kwargs: dict | None = None,
                 render: bool = True):  # fmt: skip
    """`gymnasium.make(env_id, **kwargs)`, after importing `package` (which registers
    the id; default: the id's namespace, e.g. gym_pusht for gym_pusht/PushT-v0)."""
    import gymnasium as gym

    pkg = package or (env_id.split("/", 1)[0] if "/" in env_id else None)
    if pkg:
        try:
            importlib.import_module(pkg)
        except ModuleNotFoundError as e:
            if package is not None or e.name != pkg:
                raise ValueError(f"env {env_id}: cannot import {pkg!r} ({e})") from None
    kw = dict(kwargs or {})
    if render:
        kw.setdefault("render_mode", "rgb_array")
    try:
        return gym.make(env_id, **kw)
    except gym.error.Error as e:
        raise ValueError(f"env {env_id}: {e}") from None


class GymEpisodeEnv:
    """B Gymnasium envs stepped together (see the module doc). `record`: keys of
    traces kept per step (`trace(trace, env, action)` appends them); `frame_fn`:
    env i's video frame (default: its render). `io_dtype` "float32": observations and
    actions pass through float32 on their way, as LeRobot's tensors carry them
    (`lerobot-eval`'s episodes, reproduced: docs/lerobot.md)."""

    video_prefix = "env_"
    fps = 10

    def __init__(
        self,
        make: Callable[[], object],
        n_envs: int,
        reset_options: Callable[[int], dict | None] | None = None,
        success: SuccessDecl | None = None,
        record: tuple = (),
        trace: Callable | None = None,
        frame_fn: Callable | None = None,
        fps: int | None = None,
        video_prefix: str | None = None,
        io_dtype: str | None = None,
    ):
        import gymnasium as gym
        from gymnasium.vector import AutoresetMode

        if io_dtype not in (None, "float64", "float32"):
            raise ValueError(f"io_dtype: expected float64 or float32, got {io_dtype!r}")
        self.io = None if io_dtype in (None, "float64") else np.dtype(io_dtype)
        self.n_envs = n_envs
        self.reset_options = reset_options
        self.success_rule = success or SuccessDecl()
        self.record_keys, self._trace, self._frame_fn = tuple(record), trace, frame_fn
        self.vec = gym.vector.SyncVectorEnv([make] * n_envs,
                                            autoreset_mode=AutoresetMode.DISABLED)  # fmt: skip
        if fps is not None:
            self.fps = fps
        else:
            self.fps = int(self.vec.envs[0].metadata.get("render_fps") or self.fps)
        if video_prefix is not None:
            self.video_prefix = video_prefix
        self.vec.reset(seed=0)  # every env once, so single envs can be reset alone
        self.raw: dict = {}  # the envs' last observations, by key (an array: one key)
        self.dict_obs = False
        self.ended = np.zeros(n_envs, dtype=bool)  # terminal: reset before the next step
        self.last_seed = 0
        self.traces: list = [None] * n_envs

    def _keep(self, o, i=None) -> None:
        self.dict_obs = isinstance(o, dict)
        items = o.items() if self.dict_obs else [("obs", o)]
        for k, v in items:
            if i is None or k not in self.raw:
                self.raw[k] = np.array(v)
            else:
                self.raw[k][i] = v[i]

    def reset(self, i: int, seed: int) -> bool:
        B = self.n_envs
        options = {"reset_mask": np.arange(B) == i}
        extra = self.reset_options(seed) if self.reset_options is not None else None
        options.update(extra or {})
        o, _ = self.vec.reset(seed=[seed if j == i else None for j in range(B)], options=options)
        self._keep(o, i)
        self.ended[i] = False
        self.last_seed = seed
        self.traces[i] = {key: [] for key in self.record_keys}
        return False

    def observations(self):
        if self.dict_obs:
            if self.io is None:
                return self.raw
            return {k: v.astype(self.io) if v.dtype.kind == "f" else v
                    for k, v in self.raw.items()}  # fmt: skip
        obs = self.raw["obs"]
        if self.io is not None and obs.dtype.kind == "f":
            obs = obs.astype(self.io)
        return obs.astype(np.float64) if obs.dtype.kind in "fiu" else obs

    def _success(self, reward, terminated, info) -> np.ndarray:
        rule = self.success_rule
        if rule.kind == "terminated":
            return np.asarray(terminated, bool)
        if rule.kind == "reward":
            return np.asarray(reward, np.float64) >= rule.threshold
        value = info.get(rule.key)
        if value is None:
            return np.zeros(self.n_envs, bool)
        mask = np.asarray(info.get(f"_{rule.key}", np.ones(self.n_envs, bool)), bool)
        return np.asarray(value, bool) & mask

    def step(self, action, active: np.ndarray):
        if self.io is not None:
            action = np.asarray(action).astype(self.io).astype(np.float64)
        if self.record_keys and self._trace is not None:
            for i in np.flatnonzero(active):
                self._trace(self.traces[i], self.vec.envs[i].unwrapped, np.asarray(action)[i])
        # an idle env that ended is reset first (a disabled-autoreset vector env
        # refuses to step a finished env); unseen, it keeps stepping
        for i in np.flatnonzero(self.ended & ~active):
            self.reset(int(i), self.last_seed)
        obs, r, terminated, truncated, info = self.vec.step(action)
        success = self._success(r, terminated, info)
        self._keep(obs)
        self.ended = np.asarray(terminated) | np.asarray(truncated)
        # success ends the episode unless the task runs on to its limit (Adroit's)
        return r, success, self.ended | (success & self.success_rule.ends_episode)

    def frame(self, i: int, controller, action) -> np.ndarray | None:
        if self._frame_fn is not None:
            return self._frame_fn(self.vec.envs[i], controller, action, i)
        return np.ascontiguousarray(self.vec.envs[i].render())

    def record(self, i: int, stats: EpisodeStats, recorded: bool) -> dict:
        return {
            # some envs' rewards (gym-pusht's shapely coverage) can differ in the last
            # bit between env instances for the same state; 12 decimals keep result
            # files identical
            "max_reward": None if stats.max_reward is None else round(float(stats.max_reward), 12),
            "success": bool(stats.success),
            "steps": int(stats.steps),
            **{f"_{key}": np.array(v) for key, v in (self.traces[i] or {}).items()},
        }


def _task_for_env(env_id: str, name: str | None):
    if name is not None:
        if name not in TASKS:
            raise ValueError(f"env.protocols: expected one of {sorted(TASKS)}, got {name!r}")
        return TASKS[name]
    return task_for_env(env_id)


def env_protocols(env_id: str, name: str | None = None) -> dict:
    """The protocols of `gpi eval env:ENV_ID`: the registered task's for that env (or
    the declaration's env.protocols), else one "custom" protocol (seeds 0:50)."""
    task = _task_for_env(env_id, name)
    if task is None:
        return {"custom": Protocol("custom", (0, 50), reset="env", max_steps=1000,
                                   note="no registered task for this env: --seeds")}  # fmt: skip
    return task.protocols()


@dataclass(frozen=True)
class EnvRun(RunSpec):
    """A run of `gpi eval env:ENV_ID`: `policy_file` F, or `data` D and `spec` (a
    declaration's dict; fitted in each worker: `gpi tune`); `env_id` (None: the
    declaration's); `reset`: the protocol's reset rule; `protocols`: a task name
    (None: the declaration's, else the env's registered task); `render`: whether
    frames are drawn (render_mode "rgb_array"); `io_dtype`: "float32" to pass
    observations and actions through float32 as LeRobot does."""

    policy_file: str | None = None
    data: str | None = None
    spec: dict | None = None
    env_id: str | None = None
    reset: str = "env"
    protocols: str | None = None
    render: bool = True
    io_dtype: str | None = None

    def __post_init__(self):
        super().__post_init__()
        if not self.policy_file and not (self.data and self.spec):
            raise ValueError("env: --policy-file F (from `gpi fit --data D --spec S.toml`)")
        if self.io_dtype is not None:
            check_choice("io_dtype", self.io_dtype, ("float32", "float64"))


class DeclaredEpisodeRunner(EpisodeRunnerBase):
    """The harness's runner for `gpi eval env:ENV_ID` (see the module doc), built
    from an `EnvRun`."""

    Spec = EnvRun

    def __init__(self, spec: dict | EnvRun):
        self.spec = spec = EnvRun.of(spec)
        self.n_envs = spec.envs
        if spec.policy_file:  # read once: the controller carries its declaration
            self.controller = load(spec.policy_file, n_envs=self.n_envs)
            if not isinstance(self.controller.adapter_, DeclaredAdapter):
                raise ValueError(f"{spec.policy_file}: not a policy file of a declared "
                                 "task (`gpi fit --data D --spec S.toml`)")  # fmt: skip
            self.decl = self.controller.adapter_.spec
        else:
            self.decl = TaskSpec.from_dict(spec.spec)
            self.controller = fit_declared(spec.data, self.decl)
            self.controller.resize(self.n_envs)
        env = self.decl.env
        self.env_id = spec.env_id or env.id
        if not self.env_id:
            raise ValueError("env: the declaration names no env (env.id); give env:ENV_ID")
        self.task = _task_for_env(self.env_id, spec.protocols or env.protocols)
        self.reset_rule = spec.reset
        rules = {} if self.task is None else self.task.reset_rules()
        if self.reset_rule != "env" and rules:  # a task without rules: the env's own seed rule
            if self.reset_rule not in rules:
                raise ValueError(f"reset: {self.reset_rule!r} is no reset rule of env "
                                 f"{self.env_id} ({sorted(rules) or 'none'})")  # fmt: skip
            self._reset_options = rules[self.reset_rule]
        else:
            self._reset_options = None
        self._env = None

    def check_seeds(self, seeds) -> None:
        if self.task is not None:
            self.task.check_seeds(seeds)

    def episode_env(self) -> GymEpisodeEnv:
        if self._env is None:
            self._env = GymEpisodeEnv(self.make_env, self.n_envs, self._reset_options,
                                      self.decl.success,
                                      io_dtype=self.spec.io_dtype)  # fmt: skip
        return self._env

    def describe(self) -> dict:
        p = self.controller.policy_
        return {
            "task": f"env:{self.env_id}",
            "policy": {
                "name": "gpi",
                "policy_file": self.spec.policy_file,
                "spec": self.decl.to_dict(),
                "params": p.get_config(),
                "source": p.metadata_.get("source"),
                "n_demos": p.demos_.n_episodes,
            },
            "n_demo_states": p.demos_.n_states,
            "policy_bytes": p.nbytes,
            "max_steps": self.decl.env.max_steps,
            "result": {"env_id": self.env_id, "reset_rule": self.reset_rule,
                       "io_dtype": self.spec.io_dtype or "float64"},
        }

    def make_env(self):
        env = self.decl.env
        return make_gym_env(self.env_id, env.package, env.kwargs,
                            render=self.spec.render)  # fmt: skip

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        if max_steps is None:
            raise ValueError(f"max_steps: env {self.env_id} has no step limit in the "
                             "declaration (env.max_steps) or the protocol; give "
                             "--max-steps")  # fmt: skip
        return super().run_batch(jobs, max_steps)
