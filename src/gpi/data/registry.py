"""One entry for demonstrations: `load_demos(path, format="auto")` and a registry of readers.

A reader turns one file (or folder) into a `DemoSet`: episodes of
observations and actions as the dataset stores them (env actions, in the
env's units; a task adapter turns them into GPI velocities), the per-step
arrays beside them (`extras`: rewards, images, …) and per-episode or per-file
facts (`info`). A new format registers its reader here (`register_reader`)
and every command that takes demos can read it.

Readers here:
* "dp-zarr": Diffusion Policy's replay buffer (`data/<key>`, `meta/episode_ends`),
  a `.zarr` folder or a `.zarr.zip` (`gpi.data.replay`); options `obs_key` (default "state"),
  `action_key` ("action"), `extra_keys` (e.g. ("img",));
* "episodes-npz": one array per episode and key, `demo{i}/observations`,
  `demo{i}/actions` (and e.g. `demo{i}/rewards`, as extras), as the Adroit human
  demonstrations are stored (`gpi.data.episodes_npz`);
* "robomimic": robomimic's HDF5 (`data/demo_<i>/obs/<key>`, actions, states, masks;
  `gpi.data.robomimic`), options `obs_keys` (concatenated in order) and `filter_key`;
* "aloha": ALOHA / ACT episode files (`episode_<i>.hdf5`: `/observations/qpos`,
  `/observations/images/<cam>`, `/action`; `gpi.data.aloha`), a folder or one file,
  option `image_keys`;
* "lerobot": a LeRobot dataset folder, v3.0 or v2.1 (`gpi.data.lerobot`);
* "minari": a Minari dataset folder (`gpi.data.minari_reader`);
* "gpi-npz": gpi's episode files (`gpi data generate …`, the embedded PushT
  demos): flat arrays with `episode_ends`, observations under "observations",
  "states" or "state", actions under "actions" or "action", other per-step
  arrays as extras and per-episode arrays (length E) in `info` (`gpi.data.gpi_npz`).

Every reader takes the same two options, `state_keys` (one name or several,
concatenated in order) and `action_key`; None keeps the format's own default
("observation.state"/"action" for LeRobot, "state"/"action" for the zarr, the
arm's low-dim keys/"actions" for robomimic, "observation"/"actions" for Minari,
"observations/qpos"/"action" for ALOHA).
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from gpi.data.aloha import is_aloha, read_aloha
from gpi.data.episodes_npz import is_episodes_npz, read_episodes_npz
from gpi.data.gpi_npz import is_gpi_npz, read_gpi_npz
from gpi.data.lerobot import is_lerobot, read_lerobot
from gpi.data.minari_reader import is_minari, read_minari
from gpi.data.replay import is_dp_zarr, read_dp_zarr
from gpi.data.robomimic import is_robomimic, read_robomimic
from gpi.data.types import DataError, DemoSet, reads_data

__all__ = [
    "DemoSet",
    "FORMAT_ALIASES",
    "READERS",
    "find_reader",
    "format_names",
    "load_demos",
    "register_reader",
]


@dataclass(frozen=True)
class Reader:
    name: str
    detect: Callable[[Path], bool]
    read: Callable[..., DemoSet]


READERS: dict[str, Reader] = {}


# short names the command line also takes: "zarr" is the Diffusion Policy store, "npz"
# either npz layout (the one whose arrays the file has)
FORMAT_ALIASES = {"zarr": ("dp-zarr",), "npz": ("gpi-npz", "episodes-npz")}


def register_reader(
    name: str, detect: Callable[[Path], bool], read: Callable[..., DemoSet]
) -> None:
    """Add a format: `detect(path)` says whether a path looks like it (for "auto"),
    `read(path, **options)` returns a DemoSet. The read runs under `reads_data`:
    whatever a damaged file makes it raise reaches the caller as a `DataError`."""
    READERS[name] = Reader(name, _never_raises(detect), reads_data(name)(read))


def _never_raises(detect: Callable[[Path], bool]) -> Callable[[Path], bool]:
    """A detector that fails on a damaged file says "not mine" (the file is then named
    as recognised by no reader) instead of raising its library's error."""

    def safe(p: Path) -> bool:
        try:
            return bool(detect(p))
        except Exception:  # noqa: BLE001 - EOFError, OSError, zipfile errors, …
            return False

    return safe


def format_names() -> list[str]:
    """Every name `load_demos(format=…)` takes, from the registry: "auto", each
    reader's, and the aliases (the `--format` choices of `gpi fit` and `gpi data
    convert`)."""
    return ["auto", *READERS, *FORMAT_ALIASES]


def load_demos(
    path: str | Path,
    format: str = "auto",
    state_keys=None,
    action_key: str | None = None,
    **options,
) -> DemoSet:
    """Read demonstrations from `path` with the reader of `format` ("auto": the first
    registered reader that recognises the path); `state_keys` / `action_key`: which
    arrays are the state (concatenated in order) and the action, None: the format's
    default."""
    p = Path(path).expanduser()
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or folder")
    reader = find_reader(p, format)  # its read is guarded (register_reader)
    if state_keys is not None:
        options["state_keys"] = [state_keys] if isinstance(state_keys, str) else list(state_keys)
    if action_key is not None:
        options["action_key"] = action_key
    return reader.read(p, **options)


def find_reader(p: Path, format: str = "auto") -> Reader:
    """The reader for `format` (an alias: the first of its readers that recognises
    `p`), or for "auto" the first that recognises `p`."""
    if format in FORMAT_ALIASES:
        names = FORMAT_ALIASES[format]
        found = [READERS[n] for n in names if READERS[n].detect(p)]
        if not found:
            raise DataError(_not_a_container(p) or f"{p}: not a {format} file of a kind gpi "
                            f"reads ({', '.join(names)})")  # fmt: skip
        return found[0]
    if format == "auto":
        found = [r for r in READERS.values() if r.detect(p)]
        if not found:
            raise DataError(
                _not_a_container(p)
                or f"{p}: no demonstration reader recognises it (a LeRobot folder has "
                "meta/info.json, a zarr meta/episode_ends, a Minari folder "
                f"data/metadata.json); formats: {sorted(READERS)}"
            )
        return found[0]
    if format in READERS:
        return READERS[format]
    raise ValueError(f"format: expected one of {format_names()}, got {format!r}")


def _not_a_container(p: Path) -> str | None:
    """What a file is not, by its name's promise: a .npz that is no zip archive, an
    .hdf5 without HDF5's signature (np.load calls a text file "pickled data")."""
    if not p.is_file():
        return None
    if p.suffix == ".npz" and not zipfile.is_zipfile(p):
        return f"{p}: not an npz file (an .npz is a zip archive; this one is not)"
    if p.suffix in (".hdf5", ".h5"):
        with open(p, "rb") as f:
            if f.read(8) != b"\x89HDF\r\n\x1a\n":
                return f"{p}: not an HDF5 file (no HDF5 signature)"
    return None


# -- the common options (state_keys, action_key) in the terms of each format's reader ----
def _read_robomimic(p: Path, obs_keys=None, filter_key=None, state_keys=None, action_key=None):
    if action_key not in (None, "actions"):
        raise ValueError(f"{p}: robomimic demos hold their actions in 'actions', "
                         f"not {action_key!r}")  # fmt: skip
    return read_robomimic(p, obs_keys=state_keys or obs_keys, filter_key=filter_key)


def _read_lerobot(p: Path, state_keys=None, action_key=None, image_keys=(), episodes=None):
    return read_lerobot(p, state_keys or ("observation.state",), action_key or "action",
                        image_keys=image_keys, episodes=episodes)  # fmt: skip


# in this order for "auto": the first reader that recognises a path reads it
register_reader("dp-zarr", is_dp_zarr, read_dp_zarr)
register_reader("episodes-npz", is_episodes_npz, read_episodes_npz)
register_reader("gpi-npz", is_gpi_npz, read_gpi_npz)
register_reader("robomimic", is_robomimic, _read_robomimic)
register_reader("aloha", is_aloha, read_aloha)
register_reader("lerobot", is_lerobot, _read_lerobot)
register_reader("minari", is_minari, read_minari)
