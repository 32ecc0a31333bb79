site_name: competency
site_description: Competency assessment of autonomous agents with probabilistic world models
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default

# the arrays and indexes beside the results are data, not pages
exclude_docs: |
  *.npy
  *.npz
  *.json

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true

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
            show_root_full_path: false
            members_order: source
            heading_level: 3
            show_signature_annotations: true
            separate_signature: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - The paper's tasks: tasks.md
  - How-to guides:
      - Your own task: how-to/own-task.md
      - Ensembles and trust: how-to/ensembles-trust.md
      - A Ray cluster: how-to/ray.md
      - A GPU: how-to/gpu.md
      - Validation: how-to/validation.md
      - Check your model, policy or task: how-to/conformance.md
      - Calibrate on your real runs: how-to/calibration.md
      - Where, when and which: how-to/where-when-which.md
  - Reference:
      - Python API: reference/api.md
      - Command line: reference/cli.md
      - Presets: reference/presets.md
  - Results:
      - Today's tables: results/index.md
      - Ensembles and trust: results/ensembles-trust.md
      - The Pusher's forecasts: results/pusher.md
      - Speed and scale: results/speed.md
      - Calibration on real runs: results/calibration.md
      - Where, when and which: results/where-when-which.md
      - The model suite: results/models.md
      - Hidden factors: results/hidden-factor.md
      - Ensembles on the suite: results/models-ensemble.md
      - The quick run: results/quick/report.md
      - The quick run at N = 100: results/quick-n100/report.md
      - The seed-only ensemble at N = 100: results/ensemble-quick-n100/README.md
      - quick with 0.3: results/quick-0.3/README.md
      - quick with 0.4: results/quick-0.4/README.md
  - Design: design.md
  - Changelog: changelog.md
