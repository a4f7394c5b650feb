"""Datasets: one entry for demonstrations (`load_demos`, a registry of readers), the
Diffusion Policy replay-buffer reader, verified downloads, embedded demos.

Layout: `types` (DemoSet), `paths` (default data folder), one module per format
(`replay`, `gpi_npz`, `episodes_npz`, `robomimic`, `aloha`, `lerobot`,
`minari_reader`), `registry` (imports the readers and registers them), then the
users of the registry (`pusht`, `convert`)."""

from gpi.data.registry import READERS, load_demos, register_reader
from gpi.data.types import DemoSet

__all__ = ["READERS", "DemoSet", "load_demos", "register_reader"]
