"""``reward-service serve --backend openclip:<arch>``: the backend wired into the real service.

The tiny open_clip arch (registered through open_clip's model-config mechanism) keeps the server
start fast; fidelity is the goldens' (``tests/golden/test_golden_openclip.py``).
"""

from __future__ import annotations

import base64
import os
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch
from pydantic import ValidationError

from reward_service.backends.openclip import (
    TINY_ARCH,
    OpenCLIPBackend,
    check_openclip_checkpoint,
    load_openclip,
)
from reward_service.config import Settings
from reward_service.errors import CheckpointError
from reward_service.models.digest import file_md5
from reward_service.testing import ServerProcess, free_port
from tests.paths import REPO


@pytest.mark.slow
def test_openclip_served_over_http(tmp_path: Path) -> None:
    """A real ``reward-service serve --backend openclip:<tiny arch> --input-size 48x96
    --vocabulary-file ...``: /v1/model names the backend, its grid and input size; maps of
    /v1/rewards have that grid; /v1/targets resolves by the general rules."""
    words = tmp_path / "words.txt"
    words.write_text("# first-person scenery\nwall\nfloor\n\nsky\nfloor\n")
    args = (
        "--backend", f"openclip:{TINY_ARCH}", "--input-size", "48x96",
        "--vocabulary-file", str(words),
    )  # fmt: skip
    (tmp_path / "cache").mkdir()
    with ServerProcess(tmp_path / "cache", args=args, preset="attn") as server:
        model = httpx.get(f"{server.url}/v1/model", timeout=30).json()
        assert model["name"] == f"openclip:{TINY_ARCH}" and model["synthetic"] is True
        assert (model["grid"], model["input_size"]) == ([3, 6], [48, 96])
        assert (model["templates"], model["vocabulary_size"]) == (80, 3)
        pixels = 48 * 96  # the pixel bounds scale with this backend's input, not MineCLIP's
        limits = model["limits"]
        assert (limits["max_image_pixels"], limits["max_request_pixels"]) == (
            64 * pixels,
            256 * pixels,
        )
        frame = np.random.default_rng(0).integers(0, 256, (96, 192, 3), dtype=np.uint8)
        body = {
            "frames": [{"raw": base64.b64encode(frame.tobytes()).decode(), "shape": [96, 192, 3]}],
            "instruction": "don't touch the wall, go to the red box",
        }
        rewards = httpx.post(f"{server.url}/v1/rewards", json=body, timeout=60)
        assert rewards.status_code == 200, rewards.text
        result = rewards.json()["results"][0]
        assert result["target"] == "red box"
        assert np.asarray(result["map"]).shape == (3, 6)
        targets = httpx.post(
            f"{server.url}/v1/targets", json={"instruction": "open the refrigerator"}, timeout=30
        ).json()
        assert (targets["target"], targets["object_centric"]) == ("refrigerator", True)


@pytest.mark.slow
def test_openclip_serves_a_local_state_dict_file_as_unverified(tmp_path: Path) -> None:
    """``--checkpoint FILE`` with an open_clip state dict (``torch.save(model.state_dict())``):
    the service starts (MineCLIP's md5 check is not asked), says ``unverified`` with the file's
    md5, and its embeddings are those weights' (synthetic:1's, not the fallback synthetic:0)."""
    weights = load_openclip(TINY_ARCH, "synthetic:1")
    file = tmp_path / "tiny-open-clip.pt"
    torch.save(weights.model.state_dict(), file)
    (tmp_path / "cache").mkdir()
    args = ("--backend", f"openclip:{TINY_ARCH}", "--checkpoint", str(file))
    with ServerProcess(tmp_path / "cache", args=args, preset="attn") as server:
        model = httpx.get(f"{server.url}/v1/model", timeout=30).json()
        assert (model["weights"], model["synthetic"]) == ("unverified", False)
        assert model["fingerprint"] == f"md5:{file_md5(file)}"
        assert model["source"] == str(file)
        frame = np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8)
        body = {
            "frames": [{"raw": base64.b64encode(frame.tobytes()).decode(), "shape": [64, 64, 3]}]
        }
        served = httpx.post(f"{server.url}/v1/embeddings", json=body, timeout=60)
        assert served.status_code == 200, served.text
        assert served.json()["warning"] is None  # not synthetic: no untrained-weights warning
        assert server.stop() == 0
    expected = OpenCLIPBackend(weights).encode_frames(torch.from_numpy(frame[None])).cls_embeddings
    np.testing.assert_allclose(served.json()["embeddings"], expected.numpy(), atol=1e-5)


def _serve_exits(tmp_path: Path, *flags: str, **env: str) -> subprocess.CompletedProcess[str]:
    """``reward-service serve --backend openclip:...`` as a real process that must refuse to
    start; the hub's cache is an empty directory of the test's."""
    command = [
        sys.executable, "-m", "reward_service.cli", "serve", "--cache-dir", str(tmp_path / "cache"),
        "--host", "127.0.0.1", "--port", str(free_port()), *flags,
    ]  # fmt: skip
    environment = {k: v for k, v in os.environ.items() if not k.startswith(("REWARD_", "HF_"))}
    environment |= {"HF_HOME": str(tmp_path / "hf"), **env}
    return subprocess.run(
        command, capture_output=True, text=True, timeout=120, cwd=REPO, env=environment
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("checkpoint", "expected"),
    [
        ("pretrained:openai", "could not fetch open_clip weights ViT-B-16/openai: "),
        ("{tmp}/missing.pt", "checkpoint file not found: {tmp}/missing.pt"),
    ],
    ids=["pretrained-offline", "missing-file"],
)
def test_openclip_serve_refuses_a_bad_checkpoint_in_one_line(
    tmp_path: Path, checkpoint: str, expected: str
) -> None:
    """The README's ``serve --backend openclip:ViT-B-16 --checkpoint pretrained:openai``: the
    OpenCLIP backend checks its own spec before uvicorn starts (MineCLIP's check once refused it
    as a missing file); offline, ``HF_HUB_OFFLINE=1`` makes the hub fail at once: one line on
    stderr, exit 2."""
    spec = checkpoint.format(tmp=tmp_path)
    result = _serve_exits(
        tmp_path, "--backend", "openclip:ViT-B-16", "--checkpoint", spec, HF_HUB_OFFLINE="1"
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1, result.stderr  # one line, no traceback
    assert result.stderr.startswith(f"error: {expected.format(tmp=tmp_path)}"), result.stderr
    if spec.startswith("pretrained:"):
        assert "HF_HUB_OFFLINE" in result.stderr and "local file as --checkpoint" in result.stderr


@pytest.mark.parametrize(
    ("arch", "checkpoint", "expected"),
    [
        ("ViT-B-16", "pretrained:nonesuch", "open_clip has no pretrained 'nonesuch' for ViT-B-16"),
        (TINY_ARCH, "synthetic:x", "need a non-negative integer seed, got 'synthetic:x'"),
        (TINY_ARCH, "{tmp}/missing.pt", "checkpoint file not found: {tmp}/missing.pt"),
        (TINY_ARCH, "{tmp}", "checkpoint {tmp} is a directory"),
        ("ViT-Nonesuch", "synthetic:0", "unknown open_clip architecture 'ViT-Nonesuch'"),
    ],
    ids=["unknown-tag", "bad-seed", "missing-file", "directory", "arch"],
)
def test_openclip_check_refuses_each_bad_spec_in_one_line(
    tmp_path: Path, arch: str, checkpoint: str, expected: str
) -> None:
    """What ``serve`` prints for the other refusals (the same function, in process)."""
    with pytest.raises(CheckpointError) as refused:
        check_openclip_checkpoint(arch, checkpoint.format(tmp=tmp_path))
    assert refused.value.message.startswith(expected.format(tmp=tmp_path))
    assert "\n" not in refused.value.message


def test_openclip_check_reads_each_good_spec(tmp_path: Path) -> None:
    file = tmp_path / "weights.pt"
    file.write_bytes(b"not parsed by the check: the load reads it")
    synthetic = check_openclip_checkpoint(TINY_ARCH, "synthetic:7")
    assert (synthetic.kind, synthetic.seed) == ("synthetic", 7)
    assert synthetic.fingerprint == "synthetic:7"
    local = check_openclip_checkpoint(TINY_ARCH, str(file))
    assert (local.kind, local.file, local.fingerprint) == ("unverified", file, None)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"backend": "clip:ViT-B-16"}, "String should match pattern"),
        ({"backend": "openclip:ViT-B-16"}, "needs a checkpoint"),
        (
            {"backend": "openclip:ViT-B-16", "checkpoint": "synthetic:0", "model_preset": "tiny"},
            "takes no model_preset",
        ),
        ({"input_size": "160x256"}, "input_size applies to openclip backends"),
        ({"backend": "openclip:ViT-B-16", "checkpoint": "x", "input_size": "160"}, "pattern"),
        ({"vocabulary_file": "/nonexistent/words.txt"}, "does not exist"),
    ],
)
def test_openclip_settings_refuse_contradictions(fields: dict, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        Settings(**fields)


def test_openclip_settings_accept_a_backend() -> None:
    settings = Settings(
        backend="openclip:ViT-B-16", checkpoint="pretrained:openai", input_size="240x320"
    )
    assert (settings.backend, settings.input_size) == ("openclip:ViT-B-16", "240x320")
