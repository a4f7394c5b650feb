"""One download helper for every dataset: streamed to a file, with a progress bar."""

from __future__ import annotations

import urllib.request
from pathlib import Path

from tqdm import tqdm

__all__ = ["fetch_url"]


def fetch_url(url: str, target: Path, quiet: bool = False, hint: str = "") -> Path:
    """Stream `url` into `target` (the caller stages it in a temp folder and verifies
    it before anything is installed); a failed download raises ConnectionError with
    `hint` (how to pass a local copy instead)."""
    try:
        with urllib.request.urlopen(url, timeout=60) as resp, open(target, "wb") as out:
            total = int(resp.headers.get("Content-Length") or 0)
            bar = None
            if not quiet:
                bar = tqdm(total=total or None, unit="B", unit_scale=True, desc=target.name)
            while chunk := resp.read(1 << 20):
                out.write(chunk)
                if bar is not None:
                    bar.update(len(chunk))
            if bar is not None:
                bar.close()
            if total and out.tell() != total:
                raise OSError(f"got {out.tell()} of {total} bytes")
    except OSError as exc:
        raise ConnectionError(
            f"{url}: download failed ({exc}){'; ' + hint if hint else ''}"
        ) from None
    return target
