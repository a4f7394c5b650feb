site_name: gpi — Geometry-aware Policy Imitation
site_description: Training-free imitation learning with demonstrations as curves in state space
repo_name: gpi-imitation
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
# the home page is the README (links into docs/ rewritten); see mkdocs_hooks.py
hooks:
  - mkdocs_hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
nav:
  - Home: index.md
  - Install: install.md
  - Quick start: quickstart.md
  - Your own robot: own-robot.md
  - What the policy computes: method.md
  - Why did it do that?: why.md
  - Tasks:
      - PushT: pusht.md
      - PointMaze: maze.md
      - Adroit: adroit.md
      - Robomimic: robomimic.md
      - ALOHA: aloha.md
  - Results: results.md
  - Ablation studies: studies.md
  - Datasets: datasets.md
  - File formats: formats.md
  - Protocols: protocols.md
  - LeRobot: lerobot.md
  - Ray: ray.md
  - Speed: speed.md
  - Layout: layout.md
  - API reference: api.md
