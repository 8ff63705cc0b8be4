# pre-commit install: ruff's lint (fixing what it can) and its formatter before each commit, with the ruff
# version of the `test` extra in pyproject.toml (the rev and that pin change together).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
