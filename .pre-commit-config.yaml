# pre-commit hooks for contributors: `pip install pre-commit && pre-commit install`.
# Both run the project's own pinned tools from the environment (`make lint` installs them).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff
        entry: ruff check --fix
        language: system
        types: [python]
      - id: mypy
        name: make lint (ruff + mypy on the leaves and loaders)
        entry: make lint
        language: system
        pass_filenames: false
        types: [python]
