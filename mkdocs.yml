site_name: se3jax
site_description: Interpolating and optimising rigid-body motions on SE(3), in JAX.
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Getting started: index.md
  - Conventions and SE(3): lie.md
  - Methods:
      - Exponential-map spline: expmap.md
      - Minimum acceleration: min_accel.md
      - Minimum jerk: min_jerk.md
  - Batches, gradients, devices: batching.md
  - Input validation: validation.md
  - Command line and file formats: cli.md
  - Notebooks: notebooks.md
  - API reference:
      - se3jax: api/se3jax.md
      - se3jax.lie: api/lie.md
  - Benchmarks: benchmarks.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            docstring_options:
              returns_multiple_items: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            heading_level: 2
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
