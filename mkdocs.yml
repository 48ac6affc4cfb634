# The documentation site: `pip install ".[docs]"`, then `mkdocs serve` (or `mkdocs build --strict`,
# which tests/docs/test_site.py runs: a broken link or a missing API reference fails it).
site_name: lpvfmu
site_description: From the equations of a nonlinear plant to verified FMUs of an incremental LPV controller
docs_dir: docs
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/api_reference.py
  - docs/_hooks/notebooks.py
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - "Tutorial: your own plant": tutorial.md
  - Your model:
      - Model reference: model_reference.md
      - Choosing the weights: weights.md
  - Designs and guarantees:
      - Which design: designs.md
      - What γ bounds: guarantees.md
      - "li2x: an exact incremental design": li2x.md
      - "The LTI baseline": lti.md
      - Sampled-data designs: sampled.md
      - Actuator limits and anti-windup: actuator_limits.md
      - What a run's verdict says: verdicts.md
  - Campaigns: campaign.md
  - Tool chains and platforms:
      - Tool chains: toolchains.md
      - Platforms and FMU robustness: platforms.md
      - Embedded C export: embedded_c.md
  - Limits and refused input: limits.md
  - API reference: api.md
  - Benchmarks: benchmarks.md
  - Architecture (contributors): architecture.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
