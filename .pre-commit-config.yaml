# Optional: `pip install pre-commit && pre-commit install` runs these on each commit; CI runs the
# same checks through `make lint`. Uses the venv's tools (pinned in pyproject's `lint` extra).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format
        language: system
        types: [python]
      - id: mypy-baseline
        name: mypy (baseline may only shrink)
        entry: .venv/bin/python launch/lint/mypy_baseline.py
        language: system
        pass_filenames: false
        types: [python]
