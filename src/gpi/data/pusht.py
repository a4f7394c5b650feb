"""The PushT human demonstrations (Chi et al., 2023): download, verify, load.

`download_pusht` fetches Diffusion Policy's published `pusht.zip` (or takes a
local zip / folder / `.zarr`), verifies the content and installs it as
`DEST/pusht/pusht_cchi_v7_replay.zarr`, atomically. The low-dimensional part
(state, action, episode_ends) also ships inside the package
(`pusht_lowdim.npz`, MIT license beside it), so nothing needs a download
unless images are wanted.

Beside them ships one set of demonstrations GPI generated for itself
(`pusht_generated.npz`, `load_pusht_generated`): its successful rollouts from
the human demos on the reserved seeds 10,000,000 … 10,000,999 (`gpi data
generate pusht`, round 1; 675 episodes, those that circled the block near the
goal for more than 60 steps cut where they first came near: `make
ship-pusht-generated`), which `gpi eval pusht` adds to the human demos by
default (`--demos human+generated`).
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from importlib import resources
from pathlib import Path

import numpy as np

from gpi.data.fetch import fetch_url
from gpi.data.paths import default_data_dir
from gpi.data.registry import load_demos
from gpi.data.replay import ReplayBufferError, array_sha256, lowdim_sha256, read_replay_buffer
from gpi.data.types import DataError
from gpi.io import replace_folder

__all__ = [
    "PUSHT_URL",
    "ZARR_NAME",
    "default_data_dir",
    "pusht_zarr_path",
    "download_pusht",
    "verify_pusht",
    "load_pusht_lowdim",
    "load_extra_pusht_demos",
    "load_pusht_generated",
    "PUSHT_DEMOS",
    "PushTDataMissing",
]

PUSHT_URL = "https://diffusion-policy.cs.columbia.edu/data/training/pusht.zip"
ZARR_NAME = "pusht_cchi_v7_replay.zarr"
N_EPISODES = 206
N_STEPS = 25650
# SHA-256 of data/state then data/action as little-endian float32 (computed once
# from the published file, unchanged copy in ../shared/data/pusht).
LOWDIM_SHA256 = "089ab2f3cc91895a047e2d6a6f046715f13595944df4ed41a438550df71c7f77"


# the demonstration sets a PushT policy fits: the human ones, or the human ones and the
# generated set shipped beside them (`load_pusht_generated`)
PUSHT_DEMOS = ("human+generated", "human")
GENERATED_FILE = "pusht_generated.npz"
GENERATED_SEEDS = (10_000_000, 10_001_000)  # protocols.md's reserved generation seeds
GENERATED_EPISODES = 675
# its content (lowdim_sha256), the same as `make ship-pusht-generated`'s replay buffer
GENERATED_SHA256 = "0779610e38ea8faf854e9660306fbd41eb63b9c51e517306836128999e1a71b6"


class PushTDataMissing(FileNotFoundError):
    """The dataset is not where it was looked for; the message says how to fetch it."""


def pusht_zarr_path(data_dir: str | Path | None = None) -> Path:
    """Where the full dataset lives; raises `PushTDataMissing` naming the fetch command."""
    root = Path(data_dir) if data_dir is not None else default_data_dir()
    path = root / "pusht" / ZARR_NAME
    if not path.exists():
        raise PushTDataMissing(
            f"{path}: PushT dataset not found; fetch it with "
            f"`gpi data download pusht --dest {root}`"
        )
    return path


# SHA-256 of every array of the published replay buffer (`array_sha256`: the array's
# little-endian bytes in C order), computed once from the MIT-licensed release
ARRAY_SHA256 = {
    "data/action": "6691b085749144b8db1aede97a80fb380afd08953fcd03660b441d0ffe9d6a8f",
    "data/img": "3f7650895d1a500d7162b10475df689731f4fece2b15eaf7d913a560c2a0783d",
    "data/keypoint": "2419980734c1d41050f8fbf7513031e6e784168bafbe42bcec81fdebe44c6611",
    "data/n_contacts": "3e4258a61c21da4af3257269d3300b5128f04ba3ad34ebd0d0e709489ca854d4",
    "data/state": "dcdc539bfdba9fc01cba8d2fe91cc580539ec046a88b0ffbe91be5511948d4dc",
    "meta/episode_ends": "82db02e667c59a83fedb211ab9b84182591b75009df1385210d5235197f93d72",
}


def verify_pusht(path: str | Path) -> None:
    """Check episode and step counts, the state/action checksum, and then every array
    (images, keypoints, contacts) chunk by chunk against its published checksum;
    raise naming the array if one is damaged, missing chunks, or different."""
    buf = read_replay_buffer(path, keys=("state", "action"))
    if buf.n_episodes != N_EPISODES:
        raise ReplayBufferError(f"{path}: {buf.n_episodes} episodes, expected {N_EPISODES}")
    if buf.n_steps != N_STEPS:
        raise ReplayBufferError(f"{path}: {buf.n_steps} steps, expected {N_STEPS}")
    sha = lowdim_sha256(buf.data["state"], buf.data["action"])
    if sha != LOWDIM_SHA256:
        raise ReplayBufferError(
            f"{path}: content checksum {sha[:16]}… does not match the published "
            f"dataset ({LOWDIM_SHA256[:16]}…); the copy is corrupted or a different file"
        )
    for key, want in ARRAY_SHA256.items():
        got = array_sha256(path, key)
        if got != want:
            raise ReplayBufferError(
                f"{path}: {key}: checksum {got[:16]}… does not match the published dataset "
                f"({want[:16]}…); the copy is corrupted or a different file"
            )


def _find_zarr(root: Path) -> Path:
    """The replay-buffer folder inside an extracted zip or a given folder."""
    if (root / ".zgroup").is_file() and (root / "meta").is_dir():
        return root
    hits = sorted(p for p in root.rglob(ZARR_NAME) if p.is_dir())
    if not hits:
        hits = sorted(p.parent for p in root.rglob("episode_ends") if p.parent.name == "meta")
        hits = [h.parent for h in hits]
    if not hits:
        raise ReplayBufferError(f"{root}: no {ZARR_NAME} (or replay buffer) found inside")
    return hits[0]


def _stage(source: str, work: Path, quiet: bool) -> Path:
    """Copy or extract `source` under `work`; return the staged replay-buffer folder."""
    if source.startswith(("http://", "https://")):
        hint = (
            f"pass --source with a local pusht.zip, a folder holding {ZARR_NAME}, "
            "or the .zarr itself"
        )
        source = str(fetch_url(source, work / "download.zip", quiet, hint))
    src = Path(source).expanduser()
    if not src.exists():
        raise FileNotFoundError(f"{src}: source not found")
    staged = work / "staged"
    if src.is_file():
        if not zipfile.is_zipfile(src):
            raise ReplayBufferError(f"{src}: not a zip file nor a folder")
        with zipfile.ZipFile(src) as z:
            names = z.namelist()
            if ".zgroup" in names:  # a .zarr.zip store: keys at the root
                z.extractall(staged / ZARR_NAME)
            else:
                z.extractall(staged)
        return _find_zarr(staged)
    found = _find_zarr(src)
    shutil.copytree(found, staged / ZARR_NAME)
    return staged / ZARR_NAME


def download_pusht(
    dest: str | Path | None = None, source: str | None = None, quiet: bool = False
) -> Path:
    """Fetch, verify and install the dataset; return `DEST/pusht/pusht_cchi_v7_replay.zarr`.

    Everything is staged in a temp folder inside DEST and verified before a
    rename puts it in place: an interrupted or corrupted download leaves
    nothing half-written, and an existing good copy stays untouched.
    """
    root = Path(dest).expanduser() if dest is not None else default_data_dir()
    final = root / "pusht" / ZARR_NAME
    final.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".gpi-download-", dir=final.parent))
    try:
        staged = _stage(source or PUSHT_URL, work, quiet)
        verify_pusht(staged)
        replace_folder(staged, final, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return final


def load_pusht_lowdim(path: str | Path | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(states, actions) per episode, float64; the embedded copy unless `path` is given.

    States are [agent_x, agent_y, block_x, block_y, block_angle] in pixels of
    the 512² workspace; actions the commanded agent target positions.
    """
    if path is None:
        with resources.as_file(resources.files("gpi.data").joinpath("pusht_lowdim.npz")) as f:
            demos = load_demos(f, format="gpi-npz")
    else:
        demos = load_demos(path)
    where = path if path is not None else "pusht_lowdim.npz"
    states = [_pusht_array(o, 5, where, i, "state") for i, o in enumerate(demos.observations)]
    actions = [_pusht_array(a, 2, where, i, "action") for i, a in enumerate(demos.actions)]
    return states, actions


def _pusht_array(x, width: int, where, episode: int, what: str) -> np.ndarray:
    """A PushT episode's states (T, 5) or actions (T, 2), else a DataError naming the
    file: another layout is not PushT's (one action column would be broadcast to x and
    y, four state columns would be read past)."""
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[1] != width:
        names = "[agent_x, agent_y, block_x, block_y, block_angle]" if width == 5 else "[x, y]"
        raise DataError(f"{where}: episode {episode}: {what} of shape {x.shape}; PushT's is "
                        f"(T, {width}) {names}")  # fmt: skip
    return x.astype(np.float64, copy=False)


def load_pusht_generated() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(states, actions) per episode of the generated set shipped in the package: GPI's
    successful rollouts (tuned preset, the 206 human demos) on the reserved seeds
    `GENERATED_SEEDS`, cut near the goal (`near_goal_steps` 60); the file's header
    records the generating policy and the cut."""
    with resources.as_file(resources.files("gpi.data").joinpath(GENERATED_FILE)) as f:
        states, actions = load_pusht_lowdim(f)
    sha = lowdim_sha256(np.concatenate(states), np.concatenate(actions))
    if sha != GENERATED_SHA256 or len(states) != GENERATED_EPISODES:
        raise ValueError(
            f"{GENERATED_FILE}: its content ({sha[:16]}…, {len(states)} episodes) is not the "
            f"set gpi shipped ({GENERATED_SHA256[:16]}…, {GENERATED_EPISODES}); reinstall"
        )
    return states, actions


def load_extra_pusht_demos(
    paths, episodes: int | None = None
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(states, actions) per episode of every file in `paths`, in order (e.g. from
    `gpi data generate pusht`), their first `episodes` episodes only when given."""
    states, actions = [], []
    for path in paths:
        more_states, more_actions = load_pusht_lowdim(path)
        states += more_states
        actions += more_actions
    if episodes is not None:
        if not 1 <= int(episodes) <= len(states):
            raise ValueError(
                f"extra_episodes: expected 1..{len(states)} (the extra demos' episodes), "
                f"got {episodes}"
            )
        states, actions = states[:episodes], actions[:episodes]
    return states, actions
