# The same checks as CI, run on commit: `pip install pre-commit && pre-commit install`.
# Local hooks use the tools of the active virtual environment (`pip install -e '.[test]'`), so
# their versions are the project's, not a second pinned copy.
repos:
  - repo: local
    hooks:
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types: [python]
      - id: ruff-check
        name: ruff check
        entry: ruff check --fix --exit-non-zero-on-fix
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: .ci/typecheck
        language: system
        types: [python]
        pass_filenames: false
