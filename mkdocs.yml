site_name: mobman
site_description: Constrained mobile manipulation, made measurable
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: true

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # mobman's packages live in top-level folders (envs/ is mobman.envs); docs/api/source/mobman holds
          # relative links to them, so the API is read from the source whether or not mobman is installed.
          paths: [docs/api/source]
          options:
            docstring_style: numpy
            docstring_options:
              # Types come from the signatures' annotations, not the docstrings.
              warn_missing_types: false
              # Off until prose that follows the Parameters sections of ScriptedPolicy (controllers/base.py)
              # and HybridController (controllers/hybrid.py) moves above them: numpy style reads it as
              # parameters. Set it to true then, so that a new docstring problem fails the strict build.
              warnings: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2

exclude_docs: |
  results/rl/earlier-measurements.md
  api/source/

nav:
  - Home: index.md
  - Guide:
      - Environments: guide/environments.md
      - Controllers: guide/controllers.md
      - Training and evaluating agents: guide/training.md
      - Running on a Ray cluster: guide/cluster.md
  - Results:
      - Overview: results/index.md
      - Convergence and the guarantee sweep: results/convergence.md
      - The paper's Section V example: results/section-v.md
      - Controllers against the baselines: results/comparison.md
      - Path following: results/path-following.md
      - Speed: results/speed.md
      - Physics fidelity: results/fidelity.md
      - The batched core: results/batched.md
      - The evaluation harness: results/harness.md
      - Reinforcement learning: results/rl.md
      - PPO on many envs: results/ppo-many-envs.md
      - Training speed: results/training-speed.md
  - API reference:
      - mobman.envs: api/envs.md
      - mobman.controllers: api/controllers.md
      - mobman.eval: api/eval.md
      - mobman.training: api/training.md
