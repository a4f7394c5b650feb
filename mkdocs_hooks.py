"""MkDocs hooks: the site's home page is the README, its links into docs/ made relative
to the site (the README links `docs/pusht.md`, the site `pusht.md`)."""

from pathlib import Path

from mkdocs.structure.files import File


def on_files(files, config):
    readme = Path(config["config_file_path"]).parent / "README.md"
    text = readme.read_text(encoding="utf-8").replace("](docs/", "](")
    files.append(File.generated(config, "index.md", content=text))
    return files
