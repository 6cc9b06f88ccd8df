# The documentation site: `make docs` serves it, `make test` builds it with --strict (tests/test_readme.py
# checks that this nav lists every page under docs/ and nothing else).
site_name: act3d
site_description: Act3D (CoRL 2023), 3D feature field transformers for language-conditioned 6-DoF keypose manipulation
docs_dir: docs
site_dir: build/site   # git-ignored
strict: true
exclude_docs: |
  *.py
hooks:
  - docs/sphinx_roles.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - attr_list
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            show_submodules: true
            show_root_heading: true
            show_root_full_path: true
            heading_level: 1
            members_order: source
            show_source: false
            show_if_no_docstring: false
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
            merge_init_into_class: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Data: data.md
  - Simulator: simulation.md
  - Tasks: tasks.md
  - Model: model.md
  - Training: training.md
  - Evaluation: evaluation.md
  - Gymnasium: gymnasium.md
  - Visualisation: visualisation.md
  - Serving: serving.md
  - Robot walkthrough: robot.md
  - Scale-out: scale.md
  - Results:
      - results/index.md
      - Whole benchmark: results/whole-benchmark.md
      - peract18: results/peract18.md
      - Quickstart: results/quickstart.md
      - Ablations: results/ablations.md
      - Expert demonstrations: results/demos.md
      - Speed: results/speed.md
      - Serving: results/serving.md
      - The core restructure: results/refactor-check.md
      - Viewpoints: results/viewpoints.md
  - API reference:
      - reference/index.md
      - act3d.model: reference/model.md
      - act3d.data: reference/data.md
      - act3d.sim: reference/sim.md
      - act3d.train: reference/train.md
      - act3d.policy: reference/policy.md
      - Robot side: reference/robot.md
      - act3d.viz: reference/viz.md
      - act3d.workflows: reference/workflows.md
      - act3d.geometry: reference/geometry.md
      - act3d.views: reference/views.md
      - act3d.types: reference/types.md
      - act3d.errors: reference/errors.md
