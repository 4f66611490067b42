# The documentation site: `make docs` (mkdocs build --strict into site/; CI runs it too).
# docs/hooks/site.py makes two pages at build time: index.md from README.md and the
# configuration reference from dbql_cli/config.py and conf/ (neither is committed).
site_name: dbql
site_description: A command-line experiment runner for deep RL on JANI models, with DSMC evaluation
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks/site.py
exclude_docs: |
  hooks/
# --strict fails on every warning: broken links, missing anchors, pages left out of the nav.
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
  - pymdownx.superfences
nav:
  - Getting started: index.md
  - Configuration reference: configuration.md
  # docs/tracking.md (experiment tracking), where it exists, is added here by docs/hooks/site.py
  - Reproducing the thesis:
      - reproduce.md
      - results.md
      - baselines.md
  - Extending: extending.md
  - Run directory: run-directory.md
  - Benchmarks: benchmarks.md
  - Internals:
      - internals.md
      - goexplore.md
      - models.md
      - momba-sampling.md
