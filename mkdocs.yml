# The documentation site: pip install -e ".[docs]", then `NO_MKDOCS_2_WARNING=1 mkdocs serve`
# (or, as CI does, `NO_MKDOCS_2_WARNING=1 mkdocs build --strict`: every warning, a broken link
# or anchor included, is an error). The variable silences the Material theme's end-of-life
# banner, which it prints on import, before this file is read: no setting here can.
site_name: carshare-env
site_description: >-
  A PettingZoo learning environment for digital-twin-empowered cooperative autonomous
  car-sharing (AoI-aware routing).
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

nav:
  - Home: index.md
  - The model: model.md
  - The env: env.md
  - Scenarios: scenarios.md
  - Disruptions: disruptions.md
  - Evaluation: evaluation.md
  - The benchmark: benchmark.md
  - On demand: on_demand.md
  - Snapshots: snapshots.md
  - Results: results.md
  - Training: training.md
  - Learned policies: learned.md
  - Other libraries: libraries.md
  - Rendering: rendering.md
  - Speed benchmarks: benchmarks.md
  - Configuration: configuration.md
  - Tests: testing.md
  - The code's shape: code.md
  - API reference: api.md

# docs/results/ holds the committed evaluator outputs the pages show (figures, summary.md,
# metrics.json); its Markdown files are data, not pages of the nav
not_in_nav: |
  /results/**

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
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
            extensions:
              - scripts/griffe_rst.py:RstDocstrings
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 3
