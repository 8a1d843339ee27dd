"""The backend registry (``reward_service/backends/registry.py``): one row per backend kind.

docs/architecture.md promises that a new model is one module plus one row; the last test adds a
backend exactly that way in a fresh interpreter and drives it through the settings, ``serve``'s
checkpoint check, the composition root, the CLI and the wire schemas.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from pydantic import ValidationError

from reward_service.backends.registry import (
    BACKENDS,
    backend_kind,
    backend_pattern,
    resolver_domain,
)
from reward_service.config import Settings
from reward_service.errors import InvalidInputError
from tests.paths import REPO


def test_backend_registry_rows_name_modules_with_check_and_build() -> None:
    import importlib

    for kind in BACKENDS:
        module = importlib.import_module(kind.module)
        assert callable(module.check) and callable(module.build), kind.module


@pytest.mark.parametrize(
    ("backend", "name", "domain", "architecture"),
    [
        ("mineclip", "mineclip", "minecraft", ""),
        ("openclip:ViT-B-16", "openclip", "general", "ViT-B-16"),
    ],
)
def test_backend_registry_reads_a_backend_value(
    backend: str, name: str, domain: str, architecture: str
) -> None:
    kind = backend_kind(backend)
    assert (kind.name, kind.domain, kind.architecture(backend)) == (name, domain, architecture)
    assert resolver_domain(name) == domain
    assert Settings.model_fields["backend"].metadata[0].pattern == backend_pattern()


@pytest.mark.parametrize("backend", ["clip:ViT-B-16", "mineclip:attn", "openclip", "openclip:"])
def test_backend_registry_refuses_what_no_row_spells(backend: str) -> None:
    with pytest.raises(InvalidInputError, match="expected mineclip or openclip:<arch>"):
        backend_kind(backend)
    with pytest.raises(ValidationError, match="String should match pattern"):
        Settings(backend=backend, checkpoint="synthetic:0")


def test_backend_registry_flags_follow_the_row() -> None:
    """``--input-size`` and ``--model-preset`` apply where the row says; ``--checkpoint`` is
    required where it says."""
    with pytest.raises(ValidationError, match="input_size applies to openclip backends"):
        Settings(backend="mineclip", input_size="64x64")
    with pytest.raises(ValidationError, match="the openclip backend takes no model_preset"):
        Settings(backend="openclip:ViT-B-16", checkpoint="synthetic:0", model_preset="tiny")
    with pytest.raises(ValidationError, match="the openclip backend needs a checkpoint: synthetic"):
        Settings(backend="openclip:ViT-B-16")
    assert Settings(backend="mineclip").checkpoint is None  # falls back to the cached weights


COLOUR_MODULE = '''
"""A third backend kind for the registry test: tests.test_backends's colour backend."""
import dataclasses

from reward_service.errors import CheckpointError
from tests.test_backends import ColourBackend


class Colour(ColourBackend):
    info = dataclasses.replace(ColourBackend.info, backend="colour", architecture="rgb")


def check(settings):
    if settings.checkpoint != "colour:1":
        raise CheckpointError(f"the colour backend takes colour:1, not {settings.checkpoint}")


def build(settings):
    check(settings)
    return Colour()
'''

COLOUR_PROBE = """
import contextlib, io, json, sys
import cv2, numpy as np
from reward_service.backends import registry

registry.BACKENDS += (
    registry.BackendKind(
        name="colour", module="colour_backend", domain="general", checkpoints="colour:1",
        vocabulary="three colours",
    ),
)
from reward_service.app import build_engine, create_app
from reward_service.cli import main
from reward_service.config import Settings

report = {}
settings = Settings(backend="colour", checkpoint="colour:1")
engine = build_engine(settings)
report["info"] = [engine.info.backend, engine.info.architecture, engine.resolver.domain]
report["target"] = engine.resolver.per_frame(1, instructions="walk to the red box")[0]
err = io.StringIO()
with contextlib.redirect_stderr(err):
    report["serve"] = main(["serve", "--backend", "colour", "--checkpoint", "colour:2"])
report["serve_err"] = err.getvalue()
frame = np.zeros((8, 12, 3), np.uint8)
frame[..., 0] = 255  # BGR blue: the sky
cv2.imwrite(sys.argv[1], frame)
out = io.StringIO()
with contextlib.redirect_stdout(out):
    report["score"] = main(
        ["score", sys.argv[1], "--target", "cow", "--backend", "colour", "--checkpoint", "colour:1"]
    )
report["score_out"] = out.getvalue()
schema = create_app(settings).openapi()["components"]["schemas"]["ModelInfoResponse"]
report["schema"] = schema["properties"]["backend"]["description"]
print(json.dumps(report))
"""


@pytest.mark.slow
def test_backend_registry_a_new_backend_is_one_module_and_one_row(tmp_path: Path) -> None:
    """What docs/architecture.md says a new model takes, and nothing more: the settings accept
    ``--backend colour``, ``serve`` runs the colour module's check (one line, exit 2), the
    composition root builds it with its row's resolver domain, ``score`` scores with it, and
    ``/v1/model``'s schema lists it."""
    import json

    (tmp_path / "colour_backend.py").write_text(COLOUR_MODULE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO)])}
    env = {k: v for k, v in env.items() if not k.startswith("REWARD_SERVICE_")}
    result = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(COLOUR_PROBE), str(tmp_path / "sky.png")],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["info"] == ["colour", "rgb", "general"]
    assert report["target"] == "red box"  # the general rules (Minecraft's know no boxes)
    assert report["serve"] == 2
    assert report["serve_err"] == "error: the colour backend takes colour:1, not colour:2\n"
    assert report["score"] == 0
    row = report["score_out"].splitlines()[1].split("\t")
    assert (row[1], float(row[2])) == ("cow", 0.0)  # all sky: no cow anywhere
    assert "colour" in report["schema"]
