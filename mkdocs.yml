# The documentation site: `mkdocs build --strict` (CI builds it through tests/test_docs.py, so a
# broken link, a missing page or a missing anchor fails the suite); `mkdocs serve` to browse.
site_name: msrs-torchrl
site_description: Goal-conditioned RL path planning for modular self-reconfigurable satellites, on TorchRL
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
nav:
  - Home: index.md
  - Planning one reconfiguration: planning.md
  - Pretrained models: models.md
  - Results:
      - "The paper's protocol": results.md
      - Any start to any goal: results-general.md
      - Scaling: scaling.md
      - Twenty modules and beyond: large-n.md
      - Classical peer (Sung et al.): classical-peer.md
  - Training and sweeps: training.md
  - Stops and resume: stops.md
  - Environment: environment.md
  - Gymnasium and Stable-Baselines3: gymnasium.md
  - Hindsight relabelling: her.md
  - Use HindsightRelabel in your project: her-library.md
  - Evaluation and the exact planner: evaluation.md
  - Performance: performance.md
  - Bad input: bad-input.md
  - Scripts: scripts.md
  - Architecture: architecture.md
  - The pivoting cube model: spec/pivoting-cube-model.md
