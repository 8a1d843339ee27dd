"""import_weights and ``reward-service weights import`` on real files."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest

from reward_service.cli import main
from reward_service.errors import CheckpointError
from reward_service.weights.fetch import OFFICIAL_ATTN_MD5
from reward_service.weights.importing import import_weights


@pytest.fixture(autouse=True)
def clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in list(os.environ):
        if name.startswith("REWARD_SERVICE_"):
            monkeypatch.delenv(name)


@pytest.fixture
def downloaded(tmp_path: Path) -> Path:
    """A "browser download" of a checkpoint: 3 MB of random bytes (several copy chunks)."""
    path = tmp_path / "Downloads" / "attn.pth"
    path.parent.mkdir()
    path.write_bytes(os.urandom(3 * (1 << 20) + 4321))
    return path


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def _entries(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_weights_import_copies_verified_file(downloaded: Path, tmp_path: Path) -> None:
    dest = tmp_path / "cache" / "weights" / "attn.pth"
    path = import_weights(downloaded, dest, expected_md5=_md5(downloaded), progress=True)
    assert path == dest
    assert dest.read_bytes() == downloaded.read_bytes()
    assert _entries(dest.parent) == ["attn.pth"]  # the temporary copy was renamed, not left


def test_weights_import_is_idempotent(downloaded: Path, tmp_path: Path) -> None:
    dest = tmp_path / "weights" / "attn.pth"
    md5 = _md5(downloaded)
    import_weights(downloaded, dest, expected_md5=md5, progress=False)
    before = dest.stat()
    import_weights(downloaded, dest, expected_md5=md5, progress=False)
    after = dest.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)  # not rewritten
    assert import_weights(dest, dest, expected_md5=md5, progress=False) == dest  # in place


def test_weights_import_replaces_a_different_file(downloaded: Path, tmp_path: Path) -> None:
    dest = tmp_path / "weights" / "attn.pth"
    dest.parent.mkdir()
    dest.write_bytes(b"x" * downloaded.stat().st_size)  # same size, other bytes
    import_weights(downloaded, dest, expected_md5=_md5(downloaded), progress=False)
    assert dest.read_bytes() == downloaded.read_bytes()
    assert _entries(dest.parent) == ["attn.pth"]


def test_weights_import_unknown_md5_is_refused(downloaded: Path, tmp_path: Path) -> None:
    dest = tmp_path / "weights" / "attn.pth"
    with pytest.raises(CheckpointError) as info:
        import_weights(downloaded, dest, progress=False)
    message = info.value.message
    assert _md5(downloaded) in message and OFFICIAL_ATTN_MD5 in message
    assert "--allow-unknown-weights" in message
    assert not dest.exists()
    assert _entries(dest.parent) == []  # the refused copy was removed
    import_weights(downloaded, dest, allow_unknown_weights=True, progress=False)
    assert dest.read_bytes() == downloaded.read_bytes()


def test_weights_import_bad_sources_and_destinations(downloaded: Path, tmp_path: Path) -> None:
    dest = tmp_path / "weights" / "attn.pth"
    with pytest.raises(CheckpointError, match="is a directory"):
        import_weights(downloaded.parent, dest, progress=False)
    with pytest.raises(CheckpointError, match="does not exist"):
        import_weights(tmp_path / "nope.pth", dest, progress=False)
    blocker = tmp_path / "file"
    blocker.write_bytes(b"")
    with pytest.raises(CheckpointError, match="cannot import"):
        import_weights(downloaded, blocker / "attn.pth", allow_unknown_weights=True)


def test_cli_weights_import_refuses_unknown_md5_in_one_line(
    downloaded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "cache"
    argv = ["weights", "import", str(downloaded), "--cache-dir", str(cache), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    assert "--allow-unknown-weights" in err
    assert not (cache / "weights" / "attn.pth").exists()
    assert main([*argv, "--allow-unknown-weights"]) == 0
    dest = cache / "weights" / "attn.pth"
    assert capsys.readouterr().out.strip() == str(dest)
    assert dest.read_bytes() == downloaded.read_bytes()


def test_cli_weights_import_destination_follows_settings(
    downloaded: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    configured = tmp_path / "volume" / "attn.pth"
    monkeypatch.setenv("REWARD_SERVICE_CHECKPOINT", str(configured))
    monkeypatch.setenv("REWARD_SERVICE_ALLOW_UNKNOWN_WEIGHTS", "true")
    assert main(["weights", "import", str(downloaded), "--no-progress"]) == 0
    assert capsys.readouterr().out.strip() == str(configured)
    assert configured.read_bytes() == downloaded.read_bytes()
    # synthetic in the configuration: the import still lands where serve looks by default
    monkeypatch.setenv("REWARD_SERVICE_CHECKPOINT", "synthetic:0")
    monkeypatch.setenv("REWARD_SERVICE_CACHE_DIR", str(tmp_path / "c"))
    assert main(["weights", "import", str(downloaded), "--no-progress"]) == 0
    assert (tmp_path / "c" / "weights" / "attn.pth").read_bytes() == downloaded.read_bytes()
