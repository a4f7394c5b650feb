"""`gpi data generate aloha`: scripted end-effector episodes, replayed in the joint env,
kept on success, written as ACT episode files (`gpi.data.aloha`) in a folder."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from gpi.data.aloha import write_aloha_episode
from gpi.eval.protocols import check_generation_seeds
from gpi.io import folder_mode, write_json
from gpi.tasks.aloha.env import check_task
from gpi.tasks.aloha.experts import replay, scripted_joint_actions

__all__ = ["generate_aloha_demos"]

IMAGE_SIZE = (240, 320)  # the paper's crop size (H, W)


def generate_aloha_demos(
    task: str,
    out: str | os.PathLike,
    seeds: tuple[int, int],
    n_keep: int = 50,
    cameras=("top",),
    size: tuple[int, int] = IMAGE_SIZE,
    progress: bool = True,
) -> dict:
    """Run the scripted expert on seeds A:B (reserved generation seeds, protocols.md)
    until `n_keep` replays succeed; write `episode_<i>.hdf5` and `info.json` to `out`."""

    check_task(task)
    check_generation_seeds("aloha", seeds)
    if n_keep < 1:
        raise ValueError(f"--keep: expected >= 1, got {n_keep}")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"{out}: exists and is not an empty folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    # episodes go to a folder beside `out`, renamed into place once all are written:
    # an interrupted run leaves no half-made dataset under the name asked for
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        info = _generate_into(work, task, seeds, n_keep, cameras, size, progress)
    except BaseException:  # a failed or interrupted run leaves nothing behind
        shutil.rmtree(work, ignore_errors=True)
        raise
    folder_mode(work)  # mkdtemp makes it private
    if out.exists():
        out.rmdir()  # empty (checked above)
    os.replace(work, out)
    return info


def _generate_into(work: Path, task, seeds, n_keep, cameras, size, progress) -> dict:
    """The episodes and info.json of `generate_aloha_demos`, written into `work`."""

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_keep, desc=f"aloha {task}", unit="ep")
    kept, run, failed = 0, 0, []
    for seed in range(*seeds):
        if kept == n_keep:
            break
        actions, ee_best = scripted_joint_actions(task, seed, np.random.default_rng(seed))
        rec = replay(task, seed, actions, cameras=cameras, size=size)
        run += 1
        if not rec["success"]:
            failed.append({"seed": seed, "ee_best_reward": ee_best,
                           "replay_best_reward": float(rec["reward"].max())})  # fmt: skip
            continue
        write_aloha_episode(
            work / f"episode_{kept}.hdf5", rec["qpos"], actions, qvel=rec["qvel"],
            images=rec["images"] or None, env_state=rec["env_state"],
            attrs={"task": task, "seed": seed, "generator": "gpi scripted end-effector"},
        )  # fmt: skip
        kept += 1
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    if kept == 0:
        raise ValueError(f"{task}: no replay succeeded on seeds {seeds[0]}:{seeds[1]}")
    info = {"task": task, "seeds": list(seeds), "episodes_kept": kept, "episodes_run": run,
            "replay_success": kept / run, "failed": failed, "cameras": list(cameras),
            "image_size": list(size)}  # fmt: skip
    write_json(work / "info.json", info)
    return info
