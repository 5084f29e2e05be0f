# pre-commit hooks: `pip install pre-commit && pre-commit install`, then every commit runs them
# on the files it changes (`pre-commit run --all-files` for the whole tree).  The ruff version
# is the one pinned in pyproject.toml's test extra, so that the hooks and .ci/run agree.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
  - repo: https://github.com/crate-ci/typos
    rev: v1.53.0
    hooks:
      - id: typos
  - repo: https://github.com/pre-commit/pre-commit-hooks
    rev: v6.0.0
    hooks:
      # the shipped prior's weights (about 21 MB) are the one large file the repository keeps
      - id: check-added-large-files
        args: [--maxkb=1024]
        exclude: ^coin_warp/prior/weights/prior\.safetensors$
