"""mp4 videos of episodes (PyAV, libx264), written to a temp file then renamed."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["write_mp4"]


def write_mp4(path: str | Path, frames: list[np.ndarray], fps: int = 10) -> Path:
    """Encode RGB uint8 frames (H, W, 3) as H.264 mp4 (H, W made even)."""
    import av

    if not frames:
        raise ValueError("frames: empty")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    h2, w2 = h - h % 2, w - w % 2
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    try:
        with av.open(str(tmp), mode="w") as container:
            stream = container.add_stream("libx264", rate=fps)
            stream.width, stream.height, stream.pix_fmt = w2, h2, "yuv420p"
            for f in frames:
                img = np.ascontiguousarray(np.asarray(f, dtype=np.uint8)[:h2, :w2, :3])
                for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
