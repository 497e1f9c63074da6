site_name: sb3_marlsec
site_description: >-
  A Stable-Baselines3 plugin and adversary zoo: attack a cooperative multi-agent team through one
  compromised agent, and measure how badly it breaks.
repo_name: sb3_marlsec
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Environments: guide/environments.md
      - Teams: guide/teams.md
      - "The compromised-agent MDP G_m": guide/gm.md
      - Attacks: guide/attacks.md
      - Black box: guide/blackbox.md
      - Evaluation: guide/evaluation.md
      - Zoo: guide/zoo.md
      - Training victims: guide/training.md
      - Command line: guide/cli.md
  - Design: design.md
  - Security and reliability: security.md
  - Results: results.md
  - Zoo catalogue: zoo.md
  - Performance: performance.md
  - Experiments: experiments.md
  - API reference:
      - Environments and teams: api/envs-teams.md
      - G_m, timing and objectives: api/wrappers.md
      - Attacks and the black box: api/attacks.md
      - Evaluation and the zoo: api/evaluation-zoo.md
      - Trainers: api/marl.md
  - Changelog: changelog.md
