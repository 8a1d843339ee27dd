"""The ``reward-service`` CLI, run in process through ``main([...])``."""

from __future__ import annotations

import functools
import hashlib
import os
import shlex
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
import yaml
from pydantic import BaseModel

from reward_service.cli import build_parser, env_name, main, settings_flags, settings_from_args
from reward_service.config import Settings
from tests.conftest import FRAMES_DIR
from tests.paths import REPO
from tests.servers import QuietHTTPServer, ServerProcess, free_port

OPENAPI = REPO / "openapi.yaml"
TINY_FLAGS = ["--checkpoint", "synthetic:0", "--model-preset", "tiny"]


@pytest.fixture(scope="module")
def text_cache(tiny_engine, tiny_cache_dir: Path) -> Path:
    """The session's tiny cache dir, whose text features ``tiny_engine`` has filled: the ``score``
    runs read the vocabulary from disk instead of computing it again."""
    return tiny_cache_dir


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    """The CLI reads REWARD_SERVICE_* variables: start every test without them."""
    for name in list(os.environ):
        if name.startswith("REWARD_SERVICE_"):
            monkeypatch.delenv(name)


def leaf_paths(model: type[BaseModel], prefix: tuple[str, ...] = ()) -> set[tuple[str, ...]]:
    paths: set[tuple[str, ...]] = set()
    for name, field in model.model_fields.items():
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            paths |= leaf_paths(annotation, (*prefix, name))
        else:
            paths.add((*prefix, name))
    return paths


# -------------------------------------------------------------------------- settings


def test_cli_flag_wins_over_env(monkeypatch):
    monkeypatch.setenv("REWARD_SERVICE_DTYPE", "bfloat16")
    monkeypatch.setenv("REWARD_SERVICE_BATCHING__MAX_WAIT_MS", "7")
    monkeypatch.setenv("REWARD_SERVICE_BATCHING__MAX_BATCH_FRAMES", "64")
    args = build_parser().parse_args(["serve", "--dtype", "float32", "--batching-max-wait-ms", "9"])
    settings = settings_from_args(args)
    assert settings.dtype == "float32"
    assert settings.batching.max_wait_ms == 9.0
    assert settings.batching.max_batch_frames == 64  # env still fills the flags not given


def test_cli_env_used_without_flag(monkeypatch):
    monkeypatch.setenv("REWARD_SERVICE_DTYPE", "bfloat16")
    monkeypatch.setenv("REWARD_SERVICE_PORT", "9001")
    settings = settings_from_args(build_parser().parse_args(["serve"]))
    assert (settings.dtype, settings.port) == ("bfloat16", 9001)


def test_cli_flags_parse_types(tmp_path):
    args = build_parser().parse_args(
        [
            "serve",
            "--allow-unknown-weights",
            "--port",
            "0",
            "--cache-dir",
            str(tmp_path),
            "--limits-max-frames-per-request",
            "8",
            "--llm-api-key",
            "sk-test",
        ]
    )
    settings = settings_from_args(args)
    assert settings.allow_unknown_weights is True
    assert settings.port == 0
    assert settings.cache_dir == tmp_path
    assert settings.limits.max_frames_per_request == 8
    assert settings.llm.api_key is not None
    assert settings.llm.api_key.get_secret_value() == "sk-test"
    no = settings_from_args(build_parser().parse_args(["serve", "--no-allow-unknown-weights"]))
    assert no.allow_unknown_weights is False


def test_cli_every_settings_field_has_a_flag(capsys):
    flags = settings_flags()
    assert {path for _, path, _ in flags} == leaf_paths(Settings)
    names = [flag for flag, _, _ in flags]
    assert len(names) == len(set(names))
    with pytest.raises(SystemExit) as info:
        main(["serve", "--help"])
    assert info.value.code == 0
    help_text = capsys.readouterr().out
    for flag, path, _ in flags:
        assert flag in help_text, flag
        assert env_name(path) in help_text, env_name(path)
    assert "sk-" not in help_text


def test_cli_flag_names_and_env_names():
    flags = {path: flag for flag, path, _ in settings_flags()}
    assert flags[("batching", "max_wait_ms")] == "--batching-max-wait-ms"
    assert flags[("model_preset",)] == "--model-preset"
    assert env_name(("batching", "max_wait_ms")) == "REWARD_SERVICE_BATCHING__MAX_WAIT_MS"


def test_cli_invalid_choice_exits_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["serve", "--dtype", "float64"])
    assert info.value.code == 2
    assert "float64" in capsys.readouterr().err


# ----------------------------------------------------------------------------- serve


def test_cli_serve_without_weights_explains_how_to_get_them(tmp_path, capsys):
    assert main(["serve", "--cache-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "weights fetch" in err
    assert "synthetic:0" in err
    assert str(tmp_path / "weights" / "attn.pth") in err
    assert list(tmp_path.iterdir()) == []  # nothing was created or downloaded


@pytest.mark.parametrize(
    "argv",
    [
        ["serve", "--dtype", "float16"],
        ["serve", "--model-preset", "tiny"],
        ["serve", "--batching-max-batch-frames", "64", "--batching-max-queue-frames", "32"],
        ["score", "x.png", "--target", "cow", "--dtype", "float16"],
    ],
)
def test_cli_invalid_settings_return_2(argv, capsys):
    assert main(argv) == 2
    assert "invalid settings" in capsys.readouterr().err


# --------------------------------------------------------------------------- openapi


def test_cli_openapi_check_committed_file_is_current(capsys):
    assert main(["openapi", "--check", "--output", str(OPENAPI)]) == 0
    assert "up to date" in capsys.readouterr().out


def test_cli_openapi_check_modified_copy_fails(tmp_path, capsys):
    copy = tmp_path / "openapi.yaml"
    copy.write_text(OPENAPI.read_text("utf-8").replace("/v1/rewards", "/v1/rewardz", 1), "utf-8")
    assert main(["openapi", "--check", "--output", str(copy)]) == 1
    assert "out of date" in capsys.readouterr().err
    assert main(["openapi", "--check", "--output", str(tmp_path / "missing.yaml")]) == 1


def test_cli_openapi_writes_parseable_yaml(tmp_path):
    out = tmp_path / "spec.yaml"
    assert main(["openapi", "--output", str(out)]) == 0
    spec = yaml.safe_load(out.read_text("utf-8"))
    assert spec["openapi"].startswith("3.")
    assert "/v1/rewards" in spec["paths"]
    assert "post" in spec["paths"]["/v1/rewards"]
    assert out.read_text("utf-8") == OPENAPI.read_text("utf-8")


# ----------------------------------------------------------------------------- score


def test_cli_score_prints_table_and_writes_overlays(tmp_path, text_cache, tiny_engine, capsys):
    """Each row and overlay is its own frame's: the engine's reward, max and picture, in order."""
    from reward_service.overlay import render_overlay
    from tests.conftest import read_frame

    names = ["pig_hunt/000.png", "cow_hunt/040.png", "cow_hunt/100.png"]
    frames = [FRAMES_DIR / name for name in names]
    out = tmp_path / "overlays"
    argv = ["score", *map(str, frames), "--target", "cow", "--out", str(out), "--dtype", "float32"]
    assert main([*argv, *TINY_FLAGS, "--cache-dir", str(text_cache)]) == 0
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    assert lines[0].split("\t") == ["frame", "target", "reward", "max_prob"]
    assert len(lines) == 1 + len(frames)
    engine = tiny_engine  # the same model as the command's (synthetic:0, tiny, float32)
    rgb = [read_frame(name) for name in names]
    expected = engine.rewards(rgb, targets="cow")
    assert len(set(np.round(expected.rewards, 6))) == len(frames)  # a swapped row would show
    for index, (line, frame) in enumerate(zip(lines[1:], frames, strict=True)):
        path, target, reward, max_prob = line.split("\t")
        assert (path, target) == (str(frame), "cow")
        assert float(reward) == pytest.approx(expected.rewards[index], abs=1e-6)
        assert float(max_prob) == pytest.approx(expected.maps[index].max(), abs=1e-4)
    assert "synthetic" in captured.err.lower()
    for index, frame in enumerate(frames):
        written = cv2.imread(str(out / f"{frame.stem}_overlay.png"), cv2.IMREAD_COLOR)
        assert written is not None, frame
        image = cv2.cvtColor(written, cv2.COLOR_BGR2RGB)
        drawn = render_overlay(
            rgb[index],
            expected.maps[index],
            target="cow",
            reward=float(expected.rewards[index]),
            synthetic=True,
        )
        assert image.shape == (320, 512, 3)
        assert (image != drawn).any(axis=-1).mean() < 0.001, frame  # PNG is lossless
    assert sorted(p.name for p in out.iterdir()) == [
        "000_overlay.png",
        "040_overlay.png",
        "100_overlay.png",
    ]


def test_cli_score_instruction_and_errors(tmp_path, text_cache, capsys):
    frame = str(FRAMES_DIR / "pig_hunt" / "000.png")
    cache = ["--cache-dir", str(text_cache)]
    assert main(["score", frame, "--instruction", "hunt a pig", *TINY_FLAGS, *cache]) == 0
    assert "\tpig\t" in capsys.readouterr().out
    craft = ["score", frame, "--instruction", "craft a wooden sword", *TINY_FLAGS, *cache]
    assert main(craft) == 2
    assert "not object-centric" in capsys.readouterr().err
    missing = ["score", str(tmp_path / "nope.png"), "--target", "cow", *TINY_FLAGS, *cache]
    assert main(missing) == 2
    assert "cannot read image" in capsys.readouterr().err
    bad_kernel = ["score", frame, "--target", "cow", "--kernel", "box", *TINY_FLAGS, *cache]
    assert main(bad_kernel) == 2
    assert "unknown kernel" in capsys.readouterr().err


# --------------------------------------------------------------------- weights fetch


class QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # keep test output clean
        pass


@pytest.fixture
def served_weights(tmp_path) -> Iterator[tuple[str, bytes]]:
    """(URL, bytes) of a small attn.pth on a real HTTP server on 127.0.0.1."""
    root = tmp_path / "served"
    root.mkdir()
    payload = os.urandom(200_000)
    (root / "attn.pth").write_bytes(payload)
    handler = functools.partial(QuietHandler, directory=str(root))
    with QuietHTTPServer(("127.0.0.1", 0), handler) as server:
        thread = threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True)
        thread.start()
        try:
            yield f"http://127.0.0.1:{server.server_address[1]}/attn.pth", payload
        finally:
            server.shutdown()
            thread.join(timeout=5)


def test_cli_weights_fetch_downloads_and_verifies(served_weights, tmp_path, capsys):
    url, payload = served_weights
    md5 = hashlib.md5(payload).hexdigest()
    cache = tmp_path / "cache"
    argv = ["weights", "fetch", "--url", url, "--md5", md5, "--cache-dir", str(cache)]
    assert main([*argv, "--no-progress"]) == 0
    dest = cache / "weights" / "attn.pth"
    assert capsys.readouterr().out.strip() == str(dest)
    assert hashlib.md5(dest.read_bytes()).hexdigest() == md5
    assert sorted(p.name for p in dest.parent.iterdir()) == ["attn.pth"]  # no .part left
    # idempotent: a second run finds the verified file
    assert main([*argv, "--no-progress"]) == 0
    assert Settings(cache_dir=cache).weights_path() == dest


def test_cli_weights_fetch_wrong_md5_returns_2(served_weights, tmp_path, capsys):
    url, _ = served_weights
    cache = tmp_path / "cache"
    argv = ["weights", "fetch", "--url", url, "--md5", "0" * 32, "--cache-dir", str(cache)]
    assert main([*argv, "--no-progress"]) == 2
    assert "md5 mismatch" in capsys.readouterr().err
    assert not (cache / "weights" / "attn.pth").exists()


def test_cli_weights_fetch_dest_flag(served_weights, tmp_path, capsys):
    url, payload = served_weights
    dest = tmp_path / "models" / "mineclip.pth"
    md5 = hashlib.md5(payload).hexdigest()
    argv = ["weights", "fetch", "--url", url, "--md5", md5, "--dest", str(dest), "--no-progress"]
    assert main(argv) == 0
    assert capsys.readouterr().out.strip() == str(dest)
    assert dest.read_bytes() == payload


def test_cli_weights_fetch_synthetic_checkpoint_is_a_no_op(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("REWARD_SERVICE_CHECKPOINT", "synthetic:0")
    monkeypatch.setenv("REWARD_SERVICE_CACHE_DIR", str(tmp_path))
    assert main(["weights", "fetch", "--url", "http://127.0.0.1:9/none", "--no-progress"]) == 0
    assert "no weights to fetch" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []


def test_cli_weights_fetch_tries_each_url_in_order(served_weights, tmp_path, capsys):
    url, payload = served_weights
    missing = url.replace("attn.pth", "missing.pth")
    md5 = hashlib.md5(payload).hexdigest()
    cache = tmp_path / "cache"
    argv = ["weights", "fetch", "--md5", md5, "--cache-dir", str(cache), "--no-progress"]
    assert main([*argv, "--url", missing, "--url", url]) == 0
    assert (cache / "weights" / "attn.pth").read_bytes() == payload
    assert main([*argv, "--dest", str(tmp_path / "b.pth"), "--url", missing, "--url", missing]) == 2
    err = capsys.readouterr().err
    assert "all 2 weight sources failed:" in err
    assert err.count("HTTP 404") == 2


def test_cli_weights_fetch_urls_from_the_environment(served_weights, monkeypatch, tmp_path):
    url, payload = served_weights
    missing = url.replace("attn.pth", "missing.pth")
    monkeypatch.setenv("REWARD_SERVICE_WEIGHTS_URLS", f"{missing}, {url}")
    monkeypatch.setenv("REWARD_SERVICE_CACHE_DIR", str(tmp_path))
    md5 = hashlib.md5(payload).hexdigest()
    assert main(["weights", "fetch", "--md5", md5, "--no-progress"]) == 0
    assert (tmp_path / "weights" / "attn.pth").read_bytes() == payload
    assert Settings().weights_urls == [missing, url]


# ------------------------------------------------------------ serve: checkpoint preflight


def _serve_exits(tmp_path: Path, checkpoint: str, *flags: str, as_nobody: bool = False):
    """``reward-service serve`` as a real process that must refuse to start."""
    command = [
        sys.executable, "-m", "reward_service.cli", "serve", "--checkpoint", checkpoint,
        "--cache-dir", str(tmp_path / "cache"), "--host", "127.0.0.1", "--port", str(free_port()),
        *flags,
    ]  # fmt: skip
    if as_nobody:  # setpriv, not Popen(user=): the venv's python lives under root's home
        command = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *command]
    env = {k: v for k, v in os.environ.items() if not k.startswith("REWARD_SERVICE_")}
    return subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=REPO, env=env)


@pytest.mark.slow  # `reward-service serve` in a subprocess (_serve_exits)
@pytest.mark.parametrize(
    ("checkpoint", "flags", "expected"),
    [
        ("{tmp}/wegihts/attn.pth", (), "checkpoint file not found: {tmp}/wegihts/attn.pth"),
        ("{tmp}", (), "is a directory; pass the file inside it, e.g. --checkpoint {tmp}/attn.pth"),
        ("synthetic:O", (), "need a non-negative integer seed, got 'synthetic:O'"),
        ("{tmp}/other.pth", (), "not the official MineCLIP attn checkpoint"),
        ("{tmp}/other.pth", ("--no-allow-unknown-weights",), "--allow-unknown-weights"),
    ],
    ids=["mistyped-path", "directory", "bad-seed", "unknown-md5", "unknown-md5-names-the-flag"],
)
def test_cli_serve_bad_checkpoint_is_one_line_and_exit_2(tmp_path, checkpoint, flags, expected):
    (tmp_path / "other.pth").write_bytes(b"a file that is not the official checkpoint")
    result = _serve_exits(tmp_path, checkpoint.format(tmp=tmp_path), *flags)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1, result.stderr  # one line, no traceback
    assert result.stderr.startswith("error: ")
    assert expected.format(tmp=tmp_path) in result.stderr


@pytest.mark.slow  # `reward-service serve` in a subprocess (_serve_exits)
def test_cli_serve_unreadable_checkpoint_is_one_line_and_exit_2(tmp_path):
    checkpoint = tmp_path / "attn.pth"
    checkpoint.write_bytes(b"weights")
    checkpoint.chmod(0o000)
    # root reads anything: run as nobody, who cannot even enter pytest's tmp directory
    result = _serve_exits(tmp_path, str(checkpoint), as_nobody=os.geteuid() == 0)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1, result.stderr
    assert f"error: cannot read checkpoint {checkpoint}: Permission denied" in result.stderr


@pytest.mark.slow  # `reward-service serve` in a subprocess (_serve_exits)
def test_cli_serve_checkpoint_failing_to_load_is_one_error_line_and_exit_2(tmp_path):
    """Past the check (unknown md5 allowed), the load itself fails inside the lifespan."""
    checkpoint = tmp_path / "corrupt.pth"
    checkpoint.write_bytes(b"PK\x03\x04 a truncated zip, not a checkpoint")
    result = _serve_exits(tmp_path, str(checkpoint), "--allow-unknown-weights")
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: cannot read checkpoint {checkpoint}"), result.stderr


@pytest.mark.slow
def test_cli_serve_good_synthetic_checkpoint_still_starts(tmp_path):
    server = ServerProcess(tmp_path).start()
    try:
        assert httpx.get(f"{server.url}/readyz", timeout=10).status_code == 200
    finally:
        assert server.stop() == 0  # SIGTERM still drains through the startup-error wrapper


# --------------------------------------------------- serve: a newcomer's mistakes (issue #27)


def test_cli_mistyped_serve_flag_prints_serves_usage_and_the_closest_flag(capsys):
    with pytest.raises(SystemExit) as info:
        main(["serve", "--chekpoint", "synthetic:0"])
    err = capsys.readouterr().err
    assert info.value.code == 2
    assert err.startswith("usage: reward-service serve "), err  # serve's, not the top level's
    assert "{serve,score" not in err
    assert "unrecognized arguments: --chekpoint synthetic:0; did you mean --checkpoint?" in err


def test_cli_mistyped_nested_command_flag_names_its_own_closest_flag(capsys):
    with pytest.raises(SystemExit):
        main(["weights", "fetch", "--md6", "x", "--no-progess"])
    err = capsys.readouterr().err
    assert err.startswith("usage: reward-service weights fetch")
    assert "did you mean --md5 for --md6?; did you mean --no-progress for --no-progess?" in err


def test_cli_serve_help_starts_with_three_examples_that_parse(capsys):
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("usage: reward-service serve") and lines[2] == "examples:"
    examples = [line.strip() for line in lines[3:10] if line.strip().startswith("reward-service")]
    assert len(examples) == 3, lines[:12]
    for example in examples:  # the flags exist: a renamed one fails here, not for a reader
        args = build_parser().parse_args(shlex.split(example)[1:])
        settings_from_args(args)


def _serve_on(*flags: str) -> subprocess.CompletedProcess[str]:
    """``reward-service serve`` as a real process, on a checkpoint path that does not exist: a
    listen error reported instead proves the address was checked before the weights."""
    command = [
        sys.executable, "-m", "reward_service.cli", "serve",
        "--checkpoint", "/nonexistent/attn.pth", *flags,
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if not k.startswith("REWARD_SERVICE_")}
    return subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=REPO, env=env)


@pytest.mark.slow  # a serve process (its interpreter and imports: seconds)
def test_cli_serve_port_in_use_is_one_line_naming_port_before_the_model_loads():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = _serve_on("--host", "127.0.0.1", "--port", str(port))
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(f"error: port {port} on 127.0.0.1 is already in use")
    assert "--port" in result.stderr


@pytest.mark.slow  # a serve process (its interpreter and imports: seconds)
def test_cli_serve_socket_in_use_is_one_line_naming_uds(tmp_path):
    path = tmp_path / "reward.sock"
    with socket.socket(socket.AF_UNIX) as taken:
        taken.bind(str(path))
        taken.listen()
        result = _serve_on("--uds", str(path))
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(f"error: socket {path} is in use") and "--uds" in result.stderr


def test_listen_check_passes_a_free_port_and_a_stale_socket_file(tmp_path):
    from reward_service.errors import ListenAddressError
    from reward_service.server.listen_check import check_listen_address

    stale = tmp_path / "stale.sock"
    with socket.socket(socket.AF_UNIX) as dead:
        dead.bind(str(stale))  # the file stays, nobody listens: asyncio replaces it at bind
    check_listen_address("127.0.0.1", 0, stale)
    check_listen_address("127.0.0.1", free_port(), None)
    (tmp_path / "file").write_text("not a socket")
    with pytest.raises(ListenAddressError, match="is not a socket: pass another path with --uds"):
        check_listen_address("127.0.0.1", 0, tmp_path / "file")
