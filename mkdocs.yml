site_name: racer
site_description: learning racing agents in TORCS with TorchRL
docs_dir: docs
site_dir: build/site
strict: true
exclude_docs: |
  results/
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_source: false
            docstring_style: google
            docstring_options:
              warn_unknown_params: false  # "min_reach, max_reach: ..." documents two parameters at once
              warn_missing_types: false  # the types are in the signatures
            members_order: source
            show_submodules: false
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.snippets:  # --8<-- "results/NAME/TABLE.md": a table as an experiment's --publish wrote it
      base_path: [docs]
      check_paths: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The environment: environment.md
  - Transforms and aids: transforms.md
  - The teachers: teachers.md
  - Training: training.md
  - Tuning: tuning.md
  - Evaluation: evaluation.md
  - Statistics and attributions: statistics.md
  - Racing in traffic: traffic.md
  - Experiments: experiments.md
  - Measuring: measuring.md
  - Design: design.md
  - Results log: results.md
  - API reference:
      - reference/index.md
      - racer.protocol: reference/protocol.md
      - racer.envs: reference/envs.md
      - racer.transforms: reference/transforms.md
      - racer.track: reference/track.md
      - racer.teacher: reference/teacher.md
      - racer.laps: reference/laps.md
      - racer.warmup: reference/warmup.md
      - racer.task: reference/task.md
      - racer.evaluation: reference/evaluation.md
      - racer.models: reference/models.md
      - racer.losses: reference/losses.md
      - racer.training: reference/training.md
      - racer.tuning: reference/tuning.md
      - racer.stats: reference/stats.md
      - racer.explain: reference/explain.md
