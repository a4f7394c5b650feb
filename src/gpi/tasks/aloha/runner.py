"""The evaluation harness's runner for ALOHA sim (gym-aloha's TransferCube and Insertion).

Episodes on episode seeds (the seed rule of `env.py`), each run until the reward
reaches 4 or the 400-step horizon ends. The state policy observes [qpos,
env_state] and renders nothing; a video renders the top camera. The pixel policy
observes qpos and the top camera (240×320), embedded by the action CNN of an
encoder checkpoint whose database holds the demos. Latency is the policy call
alone: the observation in (for pixels, the rendered frame: its downsampling and
the CNN are timed, the rendering is not), the 14 joint targets out.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import gpi.encoders
from gpi.control import ObservationWrapper
from gpi.data.aloha import read_aloha
from gpi.eval.episodes import DemoTaskRun, EpisodeRunnerBase, check_choice
from gpi.tasks.aloha.env import (
    GYM_IDS,
    HORIZON,
    SUCCESS_REWARD,
    check_task,
    make_aloha_env,
    stage_flags,
)
from gpi.tasks.aloha.policy import (
    OBS_KINDS,
    AlohaGPI,
    load_pixel_policy,
    pixel_state,
    with_overrides,
)
from gpi.tasks.aloha.segment import AlohaSegmentEncoder

__all__ = [
    "AlohaEpisodeEnv",
    "AlohaEpisodeRunner",
    "AlohaRun",
    "default_encoder",
    "load_aloha_demos",
]

STATE_KEYS = ("observations/qpos", "observations/env_state")


def load_aloha_demos(task: str, path, n_demos: int | None = None):
    """(DemoSet of [qpos, env_state] states, description) from an ALOHA episode folder
    written by `gpi data generate aloha` (or any with /observations/env_state)."""
    if path is None:
        raise ValueError("--demos: an ALOHA episode folder (`gpi data generate aloha`)")
    demos = read_aloha(path, state_keys=STATE_KEYS)
    tasks = {a.get("task") for a in demos.info["attrs"]} - {None}
    if tasks and tasks != {task}:
        raise ValueError(f"--demos: {path} holds {sorted(tasks)} episodes, not {task!r}")
    if n_demos is not None:
        if not 1 <= n_demos <= demos.n_episodes:
            raise ValueError(f"--n-demos: expected 1..{demos.n_episodes}, got {n_demos}")
        demos = demos.head(n_demos, per_episode=("attrs",))
    return demos, str(path)


def default_encoder(task: str) -> Path:
    """The shipped action-CNN checkpoint of `task` (`gpi train encoder aloha`)."""
    check_task(task)
    name = f"aloha_{task.replace('-', '_')}_action"
    return Path(gpi.encoders.__file__).parent / "checkpoints" / name


ENCODERS = ("segment", "action")


@dataclass(frozen=True)
class AlohaRun(DemoTaskRun):
    """An ALOHA run (`DemoTaskRun`; `demos`: an ALOHA episode folder, state and
    segment): `obs` "state" or "pixels", with `encoder` "segment" (the objects' poses
    from the top camera, no learned model: `AlohaSegmentEncoder`, then the state
    policy; default) or "action" (the paper's action CNN, its `checkpoint` folder:
    default the shipped one); `config`: AlohaConfig fields."""

    obs: str = "state"
    encoder: str | None = None
    checkpoint: str | None = None

    def __post_init__(self):
        super().__post_init__()
        check_task(self.task)
        check_choice("obs", self.obs, OBS_KINDS)
        check_choice("policy", self.policy, ("gpi",))


class AlohaEpisodeRunner(EpisodeRunnerBase):
    """The evaluation harness's runner for ALOHA, built from an `AlohaRun`."""

    Spec = AlohaRun

    def __init__(self, spec: dict | AlohaRun):
        spec = AlohaRun.of(spec)
        task, obs = spec.task, spec.obs
        kind = spec.encoder or ("segment" if obs == "pixels" else None)
        if obs == "pixels" and kind not in ENCODERS:
            raise ValueError(f"encoder: expected one of {ENCODERS}, got {kind!r}")
        if obs == "state" and kind is not None:
            raise ValueError("encoder: only with obs 'pixels'")
        self.task, self.obs, self.encoder, self.segment = task, obs, None, None
        overrides = dict(spec.config or {})
        if kind == "action":
            if spec.n_demos is not None:  # the database is the checkpoint's, whole
                raise ValueError("n_demos: --obs pixels uses every demo of the encoder's "
                                 "database")  # fmt: skip

            folder = Path(spec.checkpoint or default_encoder(task))
            self.encoder, self.policy, demos = load_pixel_policy(task, folder, overrides)
            path, record = str(folder), self.encoder.record
            seeds = record.get("data", {}).get("seeds") or []
        else:  # the state policy, observing true poses or the segmented ones
            demos, path = load_aloha_demos(task, spec.demos, spec.n_demos)
            seeds = [a.get("seed") for a in demos.info["attrs"] if a.get("seed") is not None]
            config = with_overrides(task, overrides)
            self.policy = AlohaGPI(task, config, "state").fit(demos)
            if kind == "segment":
                self.segment = AlohaSegmentEncoder(task)
        self.extra = {
            "demos": path,
            "n_demos": demos.n_episodes,
            "n_demo_states": demos.n_steps,
            "demo_seeds": [min(seeds), max(seeds) + 1] if seeds else None,
        }
        if self.encoder is not None:
            self.extra["encoder"] = {**self.encoder.to_dict(), "kind": "action", "path": path,
                                     "epochs": record.get("epoch"),
                                     "val_loss": (record.get("history") or [{}])[-1].get(
                                         "val_loss")}  # fmt: skip
        if self.segment is not None:
            self.extra["encoder"] = {"kind": "segment", "camera": "top", "size": [240, 320]}
        render = spec.render
        self.env = AlohaEpisodeEnv(task, obs, cameras=("top",) if render or obs == "pixels" else ())
        self.controller = ObservationWrapper(self.policy, _Observe(self))

    def _observe(self, obs: dict) -> np.ndarray:
        """The policy's state of an env observation (timed as part of the policy call)."""
        if self.segment is not None:
            return self.segment(obs["qpos"], obs["images"]["top"])
        if self.encoder is None:
            return np.r_[obs["qpos"], obs["env_state"]]
        return pixel_state(self.encoder, obs["qpos"], obs["images"]["top"])

    def demo_seeds(self):
        return self.extra.get("demo_seeds")

    def describe(self) -> dict:
        return {
            "task": "aloha",
            "max_steps": HORIZON,
            "result": {
                "aloha_task": self.task,
                "env_id": GYM_IDS[self.task],
                "simulator": "gym-aloha 0.1.5 (dm_control, mujoco 3.8), joint position "
                "targets, 50 Hz",
                "success_rule": f"reward {SUCCESS_REWARD} at any step within the horizon",
                "state": list(STATE_KEYS),
            },
            "policy": {**self.policy.to_dict(), **self.extra},
            "n_demo_states": self.extra["n_demo_states"],
            "policy_bytes": int(self.policy.nbytes)
            + (self.encoder.nbytes if self.encoder is not None else 0),
        }



class _Observe:
    """The runner's observation function, with the segment encoder's per-episode
    history reset with the env (`ObservationWrapper` calls `reset`)."""

    def __init__(self, runner: AlohaEpisodeRunner):
        self.runner = runner

    def __call__(self, obs: dict) -> np.ndarray:
        return self.runner._observe(obs)

    def reset(self, env_ids=None) -> None:
        if self.runner.segment is not None:
            self.runner.segment.reset(None if env_ids is None else [0])


class AlohaEpisodeEnv:
    """One gym-aloha env under the episode loop: reset by the seed rule of `env.py`;
    success is the reward reaching 4 (it ends the episode); the reward recorded is
    the best of the episode / 4; frames: the top camera."""

    n_envs = 1
    fps = 50

    def __init__(self, task: str, obs: str, cameras: tuple):
        self.env = make_aloha_env(task, cameras=cameras)
        self.task = task
        self.video_prefix = f"aloha_{task}_{obs}_"

    def reset(self, i: int, seed: int) -> bool:
        self.obs = self.env.reset(seed)
        return False

    def observations(self) -> dict:
        return self.obs

    def step(self, action, active):
        self.obs, reward = self.env.step(action)
        success = [reward >= SUCCESS_REWARD]
        return [reward], success, success

    def frame(self, i: int, controller, action) -> np.ndarray:
        return self.obs["images"]["top"]

    def record(self, i: int, stats, recorded: bool) -> dict:
        reward = max(0.0, stats.max_reward)
        return {"max_reward": reward / SUCCESS_REWARD,
                "success": stats.success, "first_success_step": stats.first_success_step,
                "steps": stats.steps, **stage_flags(self.task, reward)}  # fmt: skip
