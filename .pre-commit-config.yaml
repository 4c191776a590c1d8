# Local hooks using the tools installed with `pip install -e ".[test]"`, so
# they run offline and with the same versions as CI (.ci/run).
#   pip install pre-commit && pre-commit install
#   pre-commit run --all-files
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (tamp, skills, robots; config in pyproject.toml)
        entry: mypy
        language: system
        types_or: [python, pyi]
        pass_filenames: false
        files: ^(tamp|skills|robots)/
