# The documentation site: `pip install -e ".[docs]"`, then `mkdocs serve` or
# `mkdocs build --strict` (what CI runs; every warning is an error).
# MkDocs Material: plain Markdown pages (the project already writes Markdown), search, strict mode.
site_name: pumpdiag
site_description: Multi-model diagnosis of slowly varying plunger-pump faults (UKF bank + SVM), after Yu et al. 2022
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false                 # no web fonts fetched: the site works offline
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.highlight
    - content.code.copy
    - toc.follow

plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen/write_reference.py      # reference/cli.md and reference/config-keys.md
  - mkdocstrings:                         # reference/api.md from pumpdiag_cli.api's docstrings
      handlers:
        python:
          options:
            docstring_style: sphinx

# the generators' sources are not pages
exclude_docs: |
  gen/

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
  - attr_list
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - Tutorials:
      - Reproduce the paper: tutorials/reproduce.md
      - Diagnose your own pump: tutorials/own-pump.md
      - Watch a running pump: tutorials/monitor.md
  - How-to guides:
      - Sweeps and clusters: how-to/sweeps.md
      - Compare methods: how-to/compare.md
      - Severity, RUL and limits: how-to/severity.md
      - Measurement files and units: how-to/measurements.md
      - Bad input: how-to/bad-input.md
      - Watch a running pump: how-to/monitor.md
  - Reference:
      - Command line: reference/cli.md
      - Run folders and conventions: reference/conventions.md
      - Configuration: reference/configuration.md
      - Config keys: reference/config-keys.md
      - Output files: reference/outputs.md
      - Package layout: reference/layout.md
      - Dependencies: reference/dependencies.md
      - Python API: reference/api.md
  - Explanation:
      - The method (SPEC): SPEC.md
      - Deviations from the paper: explanation/deviations.md
      - Why the filters assume 5 % noise: explanation/noise.md
      - What calibration can identify: explanation/calibration.md
      - Why it is fast: explanation/speed.md
  - Benchmarks and studies:
      - Overview: studies/index.md
      - Performance: studies/performance.md
      - Comparing methods: studies/compare.md
      - Severity and RUL: studies/severity.md
      - Calibration and mismatch: studies/calibration.md
  - Changelog: changelog.md
