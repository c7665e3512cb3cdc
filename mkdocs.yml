site_name: abstractor
site_description: Declarative neural reduced-dynamics (NRD) abstractions of robots.
# Built into the ignored build/ folder: `mkdocs build --strict` (CI: tests/test_docs.py).
site_dir: build/site
docs_dir: docs
strict: true
theme:
  name: readthedocs
  navigation_depth: 3
# The reference pages are generated from the code at build time (spec models, CLI, registry, errors, API).
hooks:
  - docs/hooks.py
exclude_docs: |
  *.py
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition
  - attr_list
  - def_list
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Writing plugins: plugins.md
  - Abstraction search: search.md
  - Scaling: scaling.md
  - Results: results.md
  - History: history.md
  - Troubleshooting: troubleshooting.md
  - Reference:
      - Spec: reference/spec.md
      - CLI: reference/cli.md
      - Plugins: reference/plugins.md
      - Error classes: reference/errors.md
      - API: reference/api.md
