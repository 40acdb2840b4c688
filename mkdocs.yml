site_name: cpjax
site_description: When and how to attack a trained deep-RL agent, in JAX (Critical Point, antagonist, C&W)
docs_dir: docs
strict: true
exclude_docs: |
  hooks/
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Concepts:
      - The Critical Point attack: concepts/critical-point.md
      - The antagonist: concepts/antagonist.md
      - Perturbations: concepts/perturbations.md
      - The evaluation protocol: concepts/protocol.md
  - Bring your own: bring-your-own.md
  - Retraining: retraining.md
  - Many processes and hosts: distributed.md
  - Results:
      - Overview: results/index.md
      - Driving (JAX env): results/driving.md
      - Real TORCS: results/torcs.md
      - MuJoCo: results/mujoco.md
      - Atari: results/atari.md
      - Your agent (SB3 on CartPole): results/your-agent.md
      - Search engine and throughput: results/search.md
  - API reference: api.md
  - CLI reference: cli.md
  - Architecture: architecture.md
  - Known limitations: limitations.md
  - Changelog: changelog.md
hooks:
  - docs/hooks/reference.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - pymdownx.arithmatex
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            show_signature_annotations: true
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
