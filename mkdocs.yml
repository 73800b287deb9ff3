# The documentation site: `make docs` builds it offline into site/ (strict: a broken link, a
# missing page or an unresolved API reference fails the build); `make docs-serve` serves it.
site_name: uavtrack
site_description: Cooperative multi-UAV target tracking as a batched PettingZoo environment
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default
nav:
  - Home: index.md
  - User guide:
      - Installation and tests: guide/install.md
      - Policies and the leaderboard: guide/policies-and-leaderboard.md
      - Tasks and rules: tasks.md
      - Lossy links, by policy: degradation.md
      - Training: guide/training.md
      - The environment: guide/environment.md
      - Reproducing the paper: guide/reproduce.md
      - Trust: guide/trust.md
      - Speed and scaling out: guide/speed-and-scale.md
      - Layout: guide/layout.md
      - The leaderboard's files: leaderboard.md
      - Track management under sparse sensing: robust_tracking.md
      - Scaling out: scaling.md
  - Model reference: model.md
  - Results: results.md
  - MARL algorithms: marl.md
  - Contributing: contributing.md
  - API reference:
      - uavtrack_env: api/uavtrack_env.md
      - uavtrack_env.models: api/models.md
      - baselines: api/baselines.md
      - training: api/training.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
validation:
  not_found: warn
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # our Args: sections group names ("x, y: ...") and leave types to the signatures
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
exclude_docs: |
  *.json
