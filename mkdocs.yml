# The docs site. `mkdocs build --strict` runs in CI (.ci/run): a broken link, a page missing
# from the nav or an API object that does not resolve fails the build.
site_name: vlash
site_description: Asynchronous inference for Vision-Language-Action policies that stays accurate
docs_dir: docs
site_dir: outputs/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - pymdownx.superfences
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
not_in_nav: |
  results/*
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Fine-tuning with offsets: fine-tuning.md
  - Deploy on a robot: deploying.md
  - Policy on another machine: remote.md
  - Your own environment: own-env.md
  - LeRobot's simulators: lerobot_envs.md
  - The runtime: runtime.md
  - Benchmarks:
      - Overview: benchmarks/index.md
      - Every method on equal terms: benchmarks/methods.md
      - Success vs delay: benchmarks/delays.md
      - Benchmark v2: benchmarks/v2.md
      - Manipulation: benchmarks/manipulation.md
      - Reaction latency: benchmarks/reaction.md
      - Engine and fine-tuning speed: benchmarks/engine.md
      - Exact RTC: benchmarks/rtc.md
  - Python API: api.md
