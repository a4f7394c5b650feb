"""Where datasets live on disk: the default data folder every download installs into."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["default_data_dir"]


def default_data_dir() -> Path:
    """`$GPI_DATA_DIR`, else the user cache dir (`$XDG_CACHE_HOME/gpi` or `~/.cache/gpi`)."""
    env = os.environ.get("GPI_DATA_DIR")
    if env:
        return Path(env).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME")
    return (Path(cache).expanduser() if cache else Path.home() / ".cache") / "gpi"
