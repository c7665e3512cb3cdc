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
plugins:
  - search
  # The API reference (reference/api.md, written by the hook as `::: module` blocks), read by griffe.
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_extension.py:ApiReference
            docstring_style: google
            docstring_options:
              returns_multiple_items: false
            docstring_section_style: list
            heading_level: 3
            show_root_heading: false
            show_root_toc_entry: false
            show_object_full_path: false
            show_bases: true
            show_labels: true
            show_source: false
            show_if_no_docstring: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            annotations_path: source
            line_length: 100
            merge_init_into_class: true
            inherited_members: true
            members_order: source
            group_by_category: false
            filters: ["!^_"]
            show_symbol_type_heading: true
            show_symbol_type_toc: true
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
