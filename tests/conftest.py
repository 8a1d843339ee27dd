"""Shared fixtures: golden arrays, real frames, full-size and tiny models.

Markers are given here by what a test uses, not by decorating tests one by one:

* ``golden`` — everything under ``tests/golden/`` (full-size model compared with the goldens).
* ``slow`` — everything the fast loop (``python -m pytest -q -m "not slow"``) leaves out: the
  suites of real processes and full-size models (``SLOW_SUITES``), any test that uses a real
  server or the full-size model through a fixture (``SLOW_FIXTURES``), the ``server`` half of
  the contract tests parametrised over ``api``, and the few tests that start a process by
  themselves (``SLOW_TESTS``, or ``@pytest.mark.slow`` where the test is). What stays is every
  unit test and one in-process (ASGI) contract pass.
"""

from __future__ import annotations

import fnmatch
import functools
import inspect
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

TESTS = Path(__file__).parent
DATA = TESTS / "data"
GOLDEN_DIR = DATA / "mineclip_reference"
FRAMES_DIR = DATA / "frames"

torch.set_num_threads(min(2, torch.get_num_threads()))


SLOW_SUITES = {"golden", "e2e", "reliability", "deploy", "ray", "browser"}
SLOW_FIXTURES = {
    "server",  # e2e: a `reward-service serve` subprocess
    "server_url",
    "server_api",
    "server_factory",
    "full_model",  # the full-size MineCLIP
    "full_engine",
}


SLOW_TESTS = (
    # tests that start a process without a fixture saying so (fnmatch patterns on node ids)
    # `reward-service serve` in a subprocess (ServerProcess, _serve_exits)
    "tests/test_cli.py::test_cli_serve_*checkpoint*",
    # a fuzz test: 600 loads of byte-flipped checkpoints, the longest unit test left
    "tests/test_checkpoint.py::test_load_model_corrupted_files_always_raise_checkpoint_error*",
)


PROCESS_MARKERS = ("ServerProcess(", "subprocess.", "sys.executable")
"""Text that shows a test (or one of its fixtures) starting a process: a fresh interpreter
costs seconds (torch), which is what the fast loop must not pay."""


def own_sources(item: pytest.Item) -> list[str]:
    """The source of the test function and of the fixtures it uses, where Python has it."""
    functions = [getattr(item, "function", None)]
    fixtureinfo = getattr(item, "_fixtureinfo", None)
    if fixtureinfo is not None:
        for definitions in fixtureinfo.name2fixturedefs.values():
            functions += [definition.func for definition in definitions]
    return [source for function in functions if (source := source_of(function)) is not None]


@functools.cache
def source_of(function: object) -> str | None:
    """``inspect.getsource``, once per function: parametrised tests and shared fixtures would
    otherwise re-read the same source for every collected item."""
    try:
        return inspect.getsource(function)  # type: ignore[arg-type]
    except (OSError, TypeError):
        return None


def is_slow(item: pytest.Item) -> bool:
    """Whether ``item`` needs a real server process or the full-size model."""
    suite = Path(str(item.fspath)).relative_to(TESTS).parts[:-1]
    if set(suite) & SLOW_SUITES or item.get_closest_marker("slow"):
        return True
    if any(fnmatch.fnmatchcase(item.nodeid, pattern) for pattern in SLOW_TESTS):
        return True
    if set(getattr(item, "fixturenames", ())) & SLOW_FIXTURES:
        return True
    if any(marker in source for source in own_sources(item) for marker in PROCESS_MARKERS):
        return True
    callspec = getattr(item, "callspec", None)
    return callspec is not None and callspec.params.get("api") == "server"


FAST_LOOP_EXPRESSIONS = {"not slow", "not golden and not slow", "not slow and not golden"}


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """In the fast loop, the suites whose every test is slow are not even imported: their
    imports (schemathesis, ray, the browser) cost more than many of the fast tests. The tests
    selected are the same; the full suite still collects everything."""
    fast_loop = " ".join(str(config.option.markexpr).split()) in FAST_LOOP_EXPRESSIONS
    if fast_loop and collection_path.parent == TESTS and collection_path.name in SLOW_SUITES:
        return True
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if "golden" in Path(str(item.fspath)).parts:
            item.add_marker(pytest.mark.golden)
        if is_slow(item):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def golden() -> dict[str, np.ndarray]:
    with np.load(GOLDEN_DIR / "golden.npz") as archive:
        return {name: archive[name] for name in archive.files}


@pytest.fixture(scope="session")
def golden_meta() -> dict:
    return json.loads((GOLDEN_DIR / "golden.json").read_text())


def read_frame(relative: str) -> np.ndarray:
    """A test frame as uint8 [160, 256, 3] RGB."""
    import cv2

    bgr = cv2.imread(str(FRAMES_DIR / relative), cv2.IMREAD_COLOR)
    assert bgr is not None, relative
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@pytest.fixture(scope="session")
def full_model():
    from reward_service.models.config import MINECLIP_ATTN
    from reward_service.models.synthetic import synthetic_model

    return synthetic_model(MINECLIP_ATTN, seed=0)


@pytest.fixture(scope="session")
def full_cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ``cache_dir`` laid out like the server's: ``full_engine`` keeps its text features in
    ``text/``, so anything else running the full-size ``synthetic:0`` can read them."""
    return tmp_path_factory.mktemp("full-cache")


@pytest.fixture(scope="session")
def full_engine(full_model, full_cache_dir: Path):
    from reward_service.backends.mineclip import place
    from reward_service.engine import RewardEngine
    from reward_service.models.checkpoint import LoadedModel

    loaded = LoadedModel(full_model, "synthetic", "synthetic:0", "synthetic:0")
    return RewardEngine(place(loaded), cache_dir=full_cache_dir / "text")


@pytest.fixture(scope="session")
def tiny_cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's ``cache_dir`` for tiny-model servers: ``tiny_engine`` fills its ``text/``
    once, so a test server started on this directory warms up from disk instead of recomputing the
    vocabulary."""
    return tmp_path_factory.mktemp("tiny-cache")


@pytest.fixture(scope="session")
def tiny_engine(tiny_cache_dir: Path):
    """The tiny synthetic engine (``synthetic:0``, TINY preset, float32), warm: the same model as
    every test server (``ServerProcess`` passes ``--dtype float32``), so it is the oracle for the
    numbers they return and the engine of in-process apps. One per session; a test that changes
    an engine's state (caches it counts, dtype, device, chunking) builds its own."""
    from reward_service.backends.mineclip import from_checkpoint
    from reward_service.models.config import TINY

    engine = from_checkpoint(
        "synthetic:0", config=TINY, dtype="float32", cache_dir=tiny_cache_dir / "text"
    )
    engine.warm_up()
    shutil.copytree(tiny_cache_dir / "text", warm_text_snapshot(tiny_cache_dir))
    return engine


def warm_text_snapshot(tiny_cache_dir: Path) -> Path:
    """Where ``tiny_engine`` leaves the snapshot of its text cache taken right after its
    warm-up, beside ``tiny_cache_dir`` (``mktemp`` names end in a number: no clash)."""
    return tiny_cache_dir.parent / "tiny-warm-text"


@pytest.fixture(scope="session")
def tiny_warm_text(tiny_engine, tiny_cache_dir: Path) -> Path:
    """``tiny_engine``'s text cache as its warm-up left it (the default vocabulary and the
    negative prompts; nothing the tests sharing ``tiny_cache_dir`` added since): the seed of
    :func:`copy_warm_text`. Never written to."""
    return warm_text_snapshot(tiny_cache_dir)


def copy_warm_text(tiny_warm_text: Path, destination: Path) -> Path:
    """A private, writable copy of the warm tiny text cache at ``destination``: an engine (or
    server) on ``synthetic:0`` TINY with ``cache_dir=destination`` reads the default vocabulary
    from disk instead of computing it (the cold ensemble is most of a tiny engine's cost), and
    whatever it adds stays in this copy, so no other test sees it. Text features do not depend
    on the image dtype, so bf16 engines read the same files."""
    shutil.copytree(tiny_warm_text, destination, dirs_exist_ok=True)
    return destination


def copy_warm_cache(tiny_warm_text: Path, cache_dir: Path) -> Path:
    """``cache_dir`` in the server's layout (``--cache-dir``: text features in ``text/``), with a
    private copy of the warm tiny text cache there (:func:`copy_warm_text`)."""
    copy_warm_text(tiny_warm_text, cache_dir / "text")
    return cache_dir


@pytest.fixture
def warm_cache_dir(tiny_warm_text: Path, tmp_path: Path) -> Path:
    """A ``cache_dir`` of this test's own in the server's layout (``text/`` inside), holding a
    copy of the warm tiny text cache: a ``ServerProcess(warm_cache_dir)`` (tiny, ``synthetic:0``)
    warms up from disk, and what it adds stays with this test. Tests about the cold warm-up or
    about the disk cache's growth use an empty directory instead."""
    return copy_warm_cache(tiny_warm_text, tmp_path / "warm-cache")


def assert_served_bf16(engine) -> None:
    """``engine`` scores frames with the bf16 image towers the service runs: weights converted
    once to bfloat16 and, where this CPU's oneDNN can, packed; not float32 under another name."""
    from reward_service.models.packed import PackedLinear, packing_supported

    towers = engine.backend.image_towers
    assert engine.info.dtype == "bfloat16"
    assert towers.dtype == torch.bfloat16
    assert all(p.dtype == torch.bfloat16 for p in towers.parameters())
    if packing_supported(engine.backend.device, torch.bfloat16):
        assert any(isinstance(m, PackedLinear) for m in towers.modules())
