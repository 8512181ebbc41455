# The torchpilco documentation site.
#   build:   python -m mkdocs build --strict      (the tests do this: tests/test_docs.py)
#   preview: python -m mkdocs serve
# Tutorials are the notebooks in notebooks/, rendered as they are stored (never executed
# here); docs/hooks.py adds them to the site and fills the `glob:` entries of the nav.
site_name: torchpilco
site_description: Data-efficient model-based policy search (PILCO) in PyTorch and GPyTorch, applied to legged locomotion
docs_dir: docs
strict: true

exclude_docs: |
  /hooks.py

hooks:
  - docs/hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: Light mode

nav:
  - Home: index.md
  - Shape conventions: shapes.md
  - Architecture: architecture.md
  # every notebooks/NN_*.ipynb, in file-name order (docs/hooks.py)
  - Tutorials: glob:notebooks/*.ipynb
  # the walker pages that exist, compass gait first (docs/hooks.py)
  - Walkers:
      - glob:walkers/compass_gait.md
      - glob:walkers/biped.md
      - glob:walkers/*.md
  # the experiment pages that exist (docs/hooks.py)
  - Experiments:
      - glob:policy_search.md
      - glob:compass_gait_experiment.md
      - glob:compass_gait_history.md
      - glob:biped_model.md
      - glob:biped_control.md
  - API reference:
      - api/index.md
      - api/distributions.md
      - api/models.md
      - api/propagation.md
      - glob:api/policies.md
      - glob:api/costs.md
      - glob:api/features.md
      - glob:api/pilco.md
      - glob:api/logging.md
      - glob:api/plotting.md
      - glob:api/testing.md
      - glob:api/walkers.md

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      include_source: true
      ignore_h1_titles: false
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # shapes go in backticks in the text, not as types: unannotated
              # arguments (dtype=None, device=None) are fine
              warn_missing_types: false
              # a documented argument that is not in the signature is a bug
              warn_unknown_params: true
            docstring_section_style: table
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
