"""``reward-service serve --backend openclip:<arch>``: the backend wired into the real service.

The tiny open_clip arch (registered through open_clip's model-config mechanism) keeps the server
start fast; fidelity is the goldens' (``tests/golden/test_golden_openclip.py``).
"""

from __future__ import annotations

import base64
from pathlib import Path

import httpx
import numpy as np
import pytest
from pydantic import ValidationError

from reward_service.backends.openclip import TINY_ARCH
from reward_service.config import Settings
from reward_service.testing import ServerProcess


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
