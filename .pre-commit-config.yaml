# pre-commit install: ruff on the changed files before each commit (the same check as `make lint`);
# a local hook, so it runs the ruff that `pip install -e .[test]` installed and needs no network
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff (make lint)
        entry: python -m ruff check
        language: system
        types: [python]
        exclude: ^yade_scripts/
