# qpctrl's documentation site: `make docs` builds it into site/ (open site/index.html).
#
# MkDocs with mkdocs-material and mkdocstrings-python rather than Sphinx with furo: every page was
# already Markdown (the README's sections, docs/papers.md, comparison.md, reliability.md, ui.md,
# whose tables, anchors and relative links tests read as they are), so MkDocs builds them unchanged
# where Sphinx would need MyST and a conversion of each table; mkdocstrings reads the docstrings
# statically (griffe), so the API reference builds without importing pinocchio or the compiled step;
# and `mkdocs build --strict` turns every warning (a broken link or anchor, a page missing from the
# nav, an undocumented public symbol from docs/hooks.py) into a failed build.
site_name: qpctrl
site_description: A QP whole-arm controller for two arms holding one object (a closed kinematic chain)
docs_dir: docs
site_dir: site
use_directory_urls: false # site/index.html and every page open from the disk, no server needed
strict: true
exclude_docs: |
  hooks.py
  __pycache__/

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

hooks:
  - docs/hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight:
      use_pygments: true
  - pymdownx.inlinehilite

plugins:
  - search
  - offline # the search works from site/index.html opened as a file, no server
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # the package laid out as it installs (qpctrl/tasks -> tasks/, ...): docs/hooks.py makes
          # this tree of links before the handler reads it, as `make typecheck` does for mypy
          paths: [build/docs-api]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            inherited_members: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Conventions: guide/conventions.md
      - Models: guide/models.md
      - Any robot (URDF): guide/any-robot.md
      - Bring your robot: guide/bring-your-robot.md
      - Closed-chain kinematics: guide/kinematics.md
      - The QP controller: guide/controller.md
      - The compiled step: guide/compiled-step.md
      - Dynamics and the torque QP: guide/dynamics.md
      - A MuJoCo plant: guide/mujoco-plant.md
      - Multi-point compliance: guide/compliance.md
      - Scenarios: guide/scenarios.md
      - Task and constraint stacks: guide/stacks.md
      - User-defined tasks: guide/user-tasks.md
      - Compare and sweep (Dask): guide/compare-and-sweep.md
      - Closed-chain analysis: guide/analysis.md
      - The browser UI: guide/browser-ui.md
      - "The browser UI: details": ui.md
  - The papers, item by item: papers.md
  - Benchmarks: benchmarks.md
  - Beside PlaCo, Pink and mink: comparison.md
  - Reliability: reliability.md
  - Testing: testing.md
  - Findings and limitations: findings.md
  - Layout of the code: layout.md
  - API reference:
      - Overview: api/index.md
      - Models: api/models.md
      - Kinematics: api/kinematics.md
      - Tasks: api/tasks.md
      - Constraints: api/constraints.md
      - Term kinds: api/terms.md
      - Controller: api/control.md
      - Analysis: api/analysis.md
      - Scenarios: api/scenarios.md
      - Plants: api/plants.md
      - Errors: api/errors.md
