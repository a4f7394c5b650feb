"""Safe, atomic files: npz arrays plus a JSON header; loading never unpickles."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import stat
import tempfile
import zipfile
from pathlib import Path

import numpy as np

__all__ = [
    "atomic_copy",
    "atomic_path",
    "folder_mode",
    "atomic_write_bytes",
    "content_sha256",
    "read_npz",
    "replace_folder",
    "write_json",
    "write_npz",
]

_META_KEY = "__meta_json__"


def _mode_of(path: Path) -> int:
    """The mode a replaced file keeps (a 0444 result stays read-only); a new file gets
    0644 (mkstemp makes it private; results and datasets are meant to be read)."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        return 0o644


def atomic_write_bytes(path: str | os.PathLike, write) -> Path:
    """Call `write(file)` on a temp file beside `path`, then rename it into place.

    An interruption leaves either the old file or none, never half of a new one. A
    symlink is written through (its target replaced, the link kept).
    """
    path = Path(os.path.realpath(path)) if Path(path).is_symlink() else Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _mode_of(path))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_copy(src: str | os.PathLike, dest: str | os.PathLike) -> Path:
    """Copy a file to `dest` atomically: a temp file beside it, then a rename (an
    interrupted copy leaves the old `dest` or none, never half of one)."""
    import shutil

    with open(src, "rb") as f:
        return atomic_write_bytes(dest, lambda out: shutil.copyfileobj(f, out))


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """A temp file name beside `path` for a writer that opens files by name (h5py):
    renamed to `path` (readable by all) when the block ends, removed if it raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, _mode_of(path))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def folder_mode(path: str | os.PathLike) -> None:
    """Give a staged folder (mkdtemp makes it private, drwx------) the mode a new folder
    gets under the umask, before it is renamed into place: datasets are meant to be read."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o777 & ~mask)


def replace_folder(staged: str | os.PathLike, final: str | os.PathLike, work: str | os.PathLike):
    """Move the complete folder `staged` to `final`; an existing `final` is moved into
    `work` first and put back if the rename fails, so a good copy is never lost.
    (`work`, a temp folder on the same file system, is the caller's to remove.)"""
    staged, final = Path(staged), Path(final)
    old = Path(work) / "previous"
    if final.exists():
        os.replace(final, old)
    try:
        os.replace(staged, final)
    except OSError:
        if old.exists():  # the good copy goes back before the staging folder goes
            os.replace(old, final)
        raise


_SHA_KEY = "sha256"


def content_sha256(arrays: dict[str, np.ndarray], meta: dict) -> str:
    """SHA-256 over a header (without its own checksum) and the arrays: names, dtypes,
    shapes and bytes, in name order."""
    h = hashlib.sha256()
    h.update(json.dumps({k: v for k, v in meta.items() if k != _SHA_KEY},
                        sort_keys=True).encode("utf-8"))  # fmt: skip
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"\0{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """Arrays and a JSON-serialisable `meta` dict in one .npz, written atomically, with
    a SHA-256 of both in the header (`read_npz` checks it)."""
    if _META_KEY in arrays:
        raise ValueError(f"arrays: the name {_META_KEY!r} is reserved")
    payload = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    meta = {**meta, _SHA_KEY: content_sha256(payload, meta)}
    header = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    payload[_META_KEY] = header
    return atomic_write_bytes(path, lambda f: np.savez(f, **payload))


def read_npz(
    path: str | os.PathLike, require_checksum: bool = False
) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, meta) from `write_npz`; refuses object arrays (no pickle) and a file
    whose content does not match its SHA-256 ("edited or damaged"); with
    `require_checksum`, a file without one too."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # pickled content, zipfile.BadZipFile, OSError, ...
        text = str(exc)
        if "pickle" in text or "Object arrays" in text:  # what np.load says of non-npz
            text = "not an npz file" if not zipfile.is_zipfile(path) else text
        raise ValueError(f"{path}: not a readable npz file without pickle ({text})") from None
    if _META_KEY not in arrays:
        raise ValueError(f"{path}: not a gpi file (no {_META_KEY} header)")
    try:
        meta = json.loads(arrays.pop(_META_KEY).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"{path}: its header is not JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: its header is a JSON {type(meta).__name__}, not an object")
    stored = meta.pop(_SHA_KEY, None)
    if stored is None and require_checksum:
        raise ValueError(f"{path}: no SHA-256 in its header (not written by this gpi's save)")
    if stored is not None and stored != content_sha256(arrays, meta):
        raise ValueError(f"{path}: edited or damaged (its content does not match the SHA-256 "
                         "written with it)")  # fmt: skip
    return arrays, meta


def write_text(path: str | os.PathLike, text: str) -> Path:
    """UTF-8 text, written atomically."""
    data = text.encode("utf-8")
    return atomic_write_bytes(path, lambda f: f.write(data))


def write_json(path: str | os.PathLike, obj) -> Path:
    """JSON, indented, written atomically."""
    return write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")
