# `pip install pre-commit && pre-commit install`: ruff checks and formats each commit with the
# ruff of your environment (the test extra installs it), so the hooks need no download.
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
