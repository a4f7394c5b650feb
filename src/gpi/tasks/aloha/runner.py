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

import time
from pathlib import Path

import numpy as np

from gpi.tasks.aloha.env import GYM_IDS, HORIZON, SUCCESS_REWARD, check_task, make_aloha_env

__all__ = ["AlohaEpisodeRunner", "default_encoder", "load_aloha_demos"]

STATE_KEYS = ("observations/qpos", "observations/env_state")


def load_aloha_demos(task: str, path, n_demos: int | None = None):
    """(DemoSet of [qpos, env_state] states, description) from an ALOHA episode folder
    written by `gpi data generate aloha` (or any with /observations/env_state)."""
    from gpi.data.aloha import read_aloha

    if path is None:
        raise ValueError("--demos: an ALOHA episode folder (`gpi data generate aloha`)")
    demos = read_aloha(path, state_keys=STATE_KEYS)
    tasks = {a.get("task") for a in demos.info["attrs"]} - {None}
    if tasks and tasks != {task}:
        raise ValueError(f"--demos: {path} holds {sorted(tasks)} episodes, not {task!r}")
    if n_demos is not None:
        if not 1 <= n_demos <= demos.n_episodes:
            raise ValueError(f"--n-demos: expected 1..{demos.n_episodes}, got {n_demos}")
        from gpi.data.types import DemoSet

        demos = DemoSet(observations=demos.observations[:n_demos],
                        actions=demos.actions[:n_demos], format=demos.format, path=demos.path,
                        info={**demos.info, "attrs": demos.info["attrs"][:n_demos]})  # fmt: skip
    return demos, str(path)


def default_encoder(task: str) -> Path:
    """The shipped action-CNN checkpoint of `task` (`gpi train encoder aloha`)."""
    import gpi.encoders

    check_task(task)
    name = f"aloha_{task.replace('-', '_')}_action"
    return Path(gpi.encoders.__file__).parent / "checkpoints" / name


class AlohaEpisodeRunner:
    """spec: {"task", "obs": "state" | "pixels", "demos": an ALOHA episode folder
    (state), "encoder": a checkpoint folder (pixels; default the shipped one),
    "n_demos", "config": AlohaConfig fields changed from the preset, "render": videos}."""

    def __init__(self, spec: dict):
        from gpi.tasks.aloha.policy import OBS_KINDS, AlohaGPI, with_overrides

        task = spec["task"]
        check_task(task)
        obs = spec.get("obs", "state")
        if obs not in OBS_KINDS:
            raise ValueError(f"obs: expected one of {OBS_KINDS}, got {obs!r}")
        if spec.get("policy", "gpi") != "gpi":
            raise ValueError(f"policy: expected 'gpi', got {spec.get('policy')!r}")
        self.task, self.obs, self.encoder = task, obs, None
        overrides = dict(spec.get("config") or {})
        if obs == "pixels":
            from gpi.tasks.aloha.policy import load_pixel_policy

            if spec.get("n_demos") is not None:  # the database is the checkpoint's, whole
                raise ValueError("n_demos: --obs pixels uses every demo of the encoder's "
                                 "database")  # fmt: skip

            folder = Path(spec.get("encoder") or default_encoder(task))
            self.encoder, self.policy, demos = load_pixel_policy(task, folder, overrides)
            path, record = str(folder), self.encoder.record
            seeds = record.get("data", {}).get("seeds") or []
        else:
            demos, path = load_aloha_demos(task, spec.get("demos"), spec.get("n_demos"))
            seeds = [a.get("seed") for a in demos.info["attrs"] if a.get("seed") is not None]
            self.policy = AlohaGPI(task, with_overrides(task, overrides), obs).fit(demos)
        self.extra = {
            "demos": path,
            "n_demos": demos.n_episodes,
            "n_demo_states": demos.n_steps,
            "demo_seeds": [min(seeds), max(seeds) + 1] if seeds else None,
        }
        if self.encoder is not None:
            self.extra["encoder"] = {**self.encoder.to_dict(), "path": path,
                                     "epochs": record.get("epoch"),
                                     "val_loss": (record.get("history") or [{}])[-1].get(
                                         "val_loss")}  # fmt: skip
        self.render = bool(spec.get("render"))
        cameras = ("top",) if self.render or obs == "pixels" else ()
        self.env = make_aloha_env(task, cameras=cameras)
        self._warm = False

    def _observe(self, obs: dict) -> np.ndarray:
        """The policy's state of an env observation (timed as part of the policy call)."""
        if self.encoder is None:
            return np.r_[obs["qpos"], obs["env_state"]]
        from gpi.tasks.aloha.policy import pixel_state

        return pixel_state(self.encoder, obs["qpos"], obs["images"]["top"])

    def check_seeds(self, seeds: tuple[int, int]) -> None:
        from gpi.eval.harness import check_demo_seed_overlap

        check_demo_seed_overlap(seeds, self.extra.get("demo_seeds"))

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

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        env, policy = self.env, self.policy
        if not self._warm:  # compiled kernels, not timed
            obs = env.reset(jobs[0][0])
            policy.reset(seed=0)
            for _ in range(3):
                policy.act(self._observe(obs))
            self._warm = True
        episodes, call_us = [], []
        for seed, _policy_seed, video in jobs:
            obs = env.reset(seed)
            policy.reset(seed=seed)
            frames = [] if video is not None else None
            first, steps, best = None, 0, 0.0
            while steps < max_steps:
                t = time.perf_counter()
                action = policy.act(self._observe(obs))
                call_us.append((time.perf_counter() - t) * 1e6)
                obs, reward = env.step(action)
                steps += 1
                best = max(best, reward)
                if frames is not None:
                    frames.append(obs["images"]["top"])
                if reward >= SUCCESS_REWARD:
                    first = steps
                    break
            episode = {"max_reward": best / SUCCESS_REWARD, "success": first is not None,
                       "first_success_step": first, "steps": steps}  # fmt: skip
            if frames is not None:
                from gpi.eval.video import write_mp4

                tag = "success" if first is not None else "fail"
                name = f"aloha_{self.task}_{self.obs}_seed{seed}_{tag}.mp4"
                episode["_video"] = str(write_mp4(Path(video).parent / name, frames, 50))
            episodes.append(episode)
        return {"episodes": episodes, "call_us": call_us}
