site_name: tamp — robotic architectural assembly with a UR10
site_description: Plan and build block structures with a UR10, in PyBullet or on the real arm
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Getting started: index.md
  - Spec format: specs.md
  - Block types: block_types.md
  - Pipeline and skills: pipeline.md
  - Placing environment: placing.md
  - Training policies: training.md
  - Scaling out: scaling.md
  - The real cell: real_cell.md
  - Results: results.md
  - Browser viewer: viewer.md
  - API reference: api.md
  - Contributing: contributing.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
