site_name: pansharp
site_description: Unsupervised pansharpening of satellite tiles, from the command line or Python
docs_dir: docs
site_dir: site
strict: true
not_in_nav: |
  /results/benchmarks/*.md
  /models/*.md
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            docstring_style: sphinx
            show_root_heading: true
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Guide:
      - Quickstart: guide/quickstart.md
      - prepare: guide/prepare.md
      - train: guide/train.md
      - infer: guide/infer.md
      - Many scenes and scale-out: guide/scale-out.md
      - info: guide/info.md
      - score: guide/score.md
  - Reference:
      - Conventions: reference/conventions.md
      - The physics: reference/physics.md
      - Python API: reference/api.md
      - Layout: reference/layout.md
  - Model cards: models/index.md
  - Reliability: reliability.md
  - Measurements:
      - measurements/index.md
      - Classical methods and the toolboxes' protocol: measurements/classical.md
      - Where the MS grid sits: measurements/grid.md
      - Real scenes at reduced resolution: measurements/reduced-resolution.md
      - The shipped models: measurements/models.md
      - The MTF of the real pairs: measurements/mtf.md
      - How fast --adapt learns: measurements/adapt-speed.md
      - infer on large scenes: measurements/infer-scale.md
      - score on large scenes: measurements/score-scale.md
      - The current assessment set: measurements/assessment.md
      - The paper's experiments: measurements/paper.md
      - Benchmark results (generated): results/benchmarks/index.md
      - "Reproduction: pansharpening": results/pansharpening.md
      - "Reproduction: inpainting": results/inpainting.md
