"""Where the tests find the repository: its root, computed once here for every test module."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
"""The repository root (the directory holding ``pyproject.toml``)."""

TESTS = REPO / "tests"
DATA = TESTS / "data"
