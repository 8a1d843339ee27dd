"""``score --help`` and ``inspect --help`` list the flags those commands use: the model and its
caches, not the server's port, batching, auth or connection settings."""

from __future__ import annotations

import pytest

from reward_service.cli import main

SERVER_ONLY = ("--port", "--host", "--uds", "--batching-", "--auth-", "--connections-",
               "--limits-max-body-bytes", "--shutdown-grace-s", "--decode-threads")  # fmt: skip
ENGINE = ("--checkpoint", "--model-preset", "--dtype", "--device", "--cache-dir",
          "--limits-max-text-cache-bytes", "--llm-base-url", "--kernel", "--scale")  # fmt: skip


@pytest.mark.parametrize("command", ["score", "inspect"])
def test_offline_command_help_lists_only_the_flags_it_uses(command, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for flag in SERVER_ONLY:
        assert flag not in text, flag
    for flag in ENGINE:
        assert flag in text, flag


def test_serve_help_still_lists_every_setting(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    text = capsys.readouterr().out
    assert all(flag in text for flag in SERVER_ONLY + ENGINE[:6])
