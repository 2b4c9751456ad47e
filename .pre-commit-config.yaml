# pre-commit hooks: the same checks as .ci/run, run with the project's own venv (bash tools/setup.sh makes it), so the
# versions are those pinned by the `lint` extra and nothing is downloaded. Install once: .venv/bin/pre-commit install
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (the typed packages in pyproject's [tool.mypy] files)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
