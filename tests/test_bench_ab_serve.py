"""The A/B bench (``bench/ab_serve.py``) must run each side's server from that side's source
tree: a side that silently imported this checkout would compare a change with itself and
report "no difference"."""

from __future__ import annotations

from pathlib import Path

from bench.ab_serve import REPO, TreeServer, imported_from


def test_ab_serve_imports_each_side_from_its_own_tree(tmp_path):
    other = tmp_path / "base"
    (other / "reward_service").mkdir(parents=True)
    (other / "reward_service" / "__init__.py").write_text("")
    assert imported_from(other) == (other / "reward_service" / "__init__.py").resolve()
    assert imported_from(REPO).is_relative_to(REPO)


def test_ab_serve_server_command_runs_serve_from_its_tree(tmp_path):
    server = TreeServer(Path("/somewhere/base"), tmp_path, preset="tiny")
    command = server.command()
    assert command[:2] == ["env", "PYTHONPATH=/somewhere/base"]
    assert command[3:6] == ["-P", "-m", "reward_service.cli"]  # -P: not the working directory
