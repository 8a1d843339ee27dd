"""``reward-service openapi`` finds the repository's contract wherever it runs from, and outside
a checkout it neither writes an ``openapi.yaml`` into the current directory nor calls a missing
file "out of date"."""

from __future__ import annotations

from reward_service.cli import main, repository_openapi_path
from tests.paths import DATA, REPO


def test_openapi_command_writes_the_checkout_contract_from_a_subdirectory(
    tmp_path, monkeypatch, capsys
) -> None:
    assert repository_openapi_path(DATA) == REPO / "openapi.yaml"
    checkout = tmp_path / "checkout"
    (checkout / "docs").mkdir(parents=True)
    (checkout / "pyproject.toml").write_text('[project]\nname = "reward-service"\n')
    monkeypatch.chdir(checkout / "docs")
    assert main(["openapi"]) == 0
    assert (checkout / "openapi.yaml").is_file()
    assert not (checkout / "docs" / "openapi.yaml").exists()
    assert main(["openapi", "--check"]) == 0
    assert f"{checkout / 'openapi.yaml'} is up to date" in capsys.readouterr().out


def test_openapi_command_outside_the_repository_asks_for_a_path(
    tmp_path, monkeypatch, capsys
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["openapi"]) == 2
    assert "not inside the reward-service repository" in capsys.readouterr().err
    assert main(["openapi", "--check"]) == 2
    assert list(tmp_path.iterdir()) == []  # nothing written here
    missing = tmp_path / "openapi.yaml"
    assert main(["openapi", "--check", "--output", str(missing)]) == 1
    err = capsys.readouterr().err
    assert "not found" in err and "out of date" not in err
    assert main(["openapi", "--output", str(missing)]) == 0
    assert missing.read_text().startswith("openapi: ")
    assert main(["openapi", "--check", "--output", str(missing)]) == 0
