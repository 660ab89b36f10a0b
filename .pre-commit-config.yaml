# `pre-commit install`: ruff checks the lint and the format of each commit with the ruff of your environment
# (the test extra installs both), so the hooks need no download; .ci/run runs them on every file.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude --check
        language: system
        types_or: [python, pyi]
