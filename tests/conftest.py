"""Shared fixtures: golden arrays, real frames, full-size and tiny models; the ``slow`` lint.

Marks:

* ``golden`` — everything under ``tests/golden/`` (full-size model compared with the goldens),
  given here by directory.
* ``slow`` — everything the fast loop (``python -m pytest -q -m "not slow"``) leaves out. Each slow
  test says so where it is written: ``@pytest.mark.slow``, a module's ``pytestmark``, or
  ``pytest.param(..., marks=pytest.mark.slow)`` (the ``server`` half of the contract tests'
  ``api``). Collection checks it (:func:`unmarked_slow`): a test that starts a process (its code
  or a fixture it uses contains one of ``PROCESS_MARKERS``), uses the full-size model
  (``FULL_MODEL_FIXTURES``), runs against the real server through ``api``, or lives in one of
  the all-slow suites (``SLOW_SUITES``) and is not marked slow fails the collection, by name.
  What the fast loop keeps is every unit test and one in-process (``TestClient``) contract pass.
"""

from __future__ import annotations

import functools
import inspect
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.paths import DATA, TESTS

GOLDEN_DIR = DATA / "mineclip_reference"
FRAMES_DIR = DATA / "frames"
MINECRAFT_SCENES = ("cow_hunt", "pig_hunt")
"""The real MineDojo frames under ``FRAMES_DIR`` (its ``vizdoom`` folder holds ViZDoom frames of
another size, for the demo model)."""

torch.set_num_threads(min(2, torch.get_num_threads()))


SLOW_SUITES = {"golden", "e2e", "reliability", "deploy", "ray", "browser"}
"""Suites whose every test is slow (the fast loop does not even import them)."""

FULL_MODEL_FIXTURES = {"full_model", "full_engine"}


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


def slow_reason(item: pytest.Item) -> str | None:
    """Why ``item`` must be marked slow (it needs a real process or the full-size model), or
    ``None`` where nothing shows it. Tests that are slow for other reasons (a long fuzz loop, a
    helper that starts the process) are marked all the same; this finds only what it can see."""
    suite = set(Path(str(item.fspath)).resolve().relative_to(TESTS).parts[:-1]) & SLOW_SUITES
    if suite:
        return f"in tests/{min(suite)}/, a suite the fast loop does not import"
    full_model = set(getattr(item, "fixturenames", ())) & FULL_MODEL_FIXTURES
    if full_model:
        return f"uses the full-size model ({', '.join(sorted(full_model))})"
    callspec = getattr(item, "callspec", None)
    if callspec is not None and callspec.params.get("api") == "server":
        return "runs against a real server (api=server)"
    for marker in PROCESS_MARKERS:
        if any(marker in source for source in own_sources(item)):
            return f"starts a process ({marker!r} in its code or a fixture's)"
    return None


def unmarked_slow(items: list[pytest.Item]) -> list[str]:
    """``nodeid: reason`` for every item :func:`slow_reason` calls slow that is not marked so."""
    return [
        f"{item.nodeid}: {reason}"
        for item in items
        if not item.get_closest_marker("slow") and (reason := slow_reason(item)) is not None
    ]


FAST_LOOP_EXPRESSIONS = {"not slow", "not golden and not slow", "not slow and not golden"}


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """In the fast loop, the suites whose every test is slow are not even imported: their
    imports (schemathesis, ray, the browser) cost more than many of the fast tests. The tests
    selected are the same; the full suite still collects everything."""
    fast_loop = " ".join(str(config.option.markexpr).split()) in FAST_LOOP_EXPRESSIONS
    if (
        fast_loop
        and collection_path.parent.resolve() == TESTS
        and collection_path.name in SLOW_SUITES
    ):
        return True
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark ``golden`` by directory, and fail the collection on any unmarked slow test (this
    runs before ``-m`` deselects: the fast loop checks every test it imported)."""
    for item in items:
        if "golden" in Path(str(item.fspath)).parts:
            item.add_marker(pytest.mark.golden)
    unmarked = unmarked_slow(items)
    if unmarked:
        raise pytest.UsageError(
            "tests that start a process or load the full-size model must be marked slow "
            "(@pytest.mark.slow or the module's pytestmark; see tests/conftest.py):\n  "
            + "\n  ".join(unmarked)
        )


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
