site_name: robot-embed
site_description: Robot structure and motion embeddings with tree message-passing GNNs
repo_url: ""
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
nav:
  - Getting started: index.md
  - Commands:
      - Overview: cli.md
      - generate: commands/generate.md
      - inspect: commands/inspect.md
      - ik: commands/ik.md
      - embed: commands/embed.md
      - design: commands/design.md
      - pretrain: commands/pretrain.md
      - train: commands/train.md
      - evaluate: commands/evaluate.md
      - visualize: commands/visualize.md
      - reproduce: commands/reproduce.md
      - view: commands/view.md
  - Python:
      - Tour: python.md
      - API reference: api.md
  - Results:
      - The paper pipeline: results/paper.md
      - Spatial models and real robots: results/spatial.md
      - MuJoCo robots (MJCF): results/mjcf.md
      - Closed chains: results/closed_chains.md
      - Inverse kinematics: results/ik.md
      - Design search: results/design.md
      - Speed: results/speed.md
  - Architecture: architecture.md
  - Extending: extending.md
  - Changelog: changelog.md
markdown_extensions:
  - admonition
  - attr_list
  - mkdocs-click
  - pymdownx.details
  - pymdownx.snippets:
      check_paths: true
  - pymdownx.superfences
  - tables
  - toc:
      permalink: true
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
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
