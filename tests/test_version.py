"""One version source: pyproject.toml, read through the installed metadata."""

import re
from importlib import metadata
from pathlib import Path

import pytest

import gpi
from gpi.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_the_version_is_pyprojects_everywhere(capsys):
    text = (ROOT / "pyproject.toml").read_text()
    version = re.search(r'^version = "([^"]+)"', text, flags=re.M).group(1)
    assert gpi.__version__ == metadata.version("gpi-imitation") == version
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"gpi-imitation {version}"
    assert f"version: {version}" in (ROOT / "CITATION.cff").read_text()
    assert (ROOT / "CHANGELOG.md").read_text().startswith("# Changelog")
