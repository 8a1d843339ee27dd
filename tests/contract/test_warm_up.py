"""A cold start says how far it is: warm-up progress in the log and in ``/readyz``'s 503 body, and
the readiness polls themselves are not logged at INFO (issue 16, "cold start is silent")."""

from __future__ import annotations

import logging
import re
import time
from pathlib import Path

import httpx
import pytest

from reward_service.text.warm_up import WarmUpProgress
from tests.servers import ServerProcess


class StepClock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_warm_up_progress_logs_every_tenth_not_every_word(caplog: pytest.LogCaptureFixture) -> None:
    clock = StepClock()
    logger = logging.getLogger("test.warm_up")
    progress = WarmUpProgress(clock=clock, logger=logger)
    with caplog.at_level(logging.INFO, logger="test.warm_up"):
        progress(0, 66)
        for done in range(1, 67):
            clock.now += 0.01  # fast words: only the tenths are due, never the 5 s clock
            progress(done, 66)
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0] == "warm-up: computing the text ensembles of 66 vocabulary words"
    steps = [line for line in lines if re.match(r"warm-up: \d+/66 words", line)]
    # 66 words, a line per ~7 (a tenth): about nine lines, and never one per word
    assert 8 <= len(steps) <= 10, lines
    assert steps[0].startswith("warm-up: 7/66 words (10%)")


def test_warm_up_progress_logs_slow_words_every_few_seconds(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = StepClock()
    logger = logging.getLogger("test.warm_up")
    progress = WarmUpProgress(clock=clock, logger=logger)
    with caplog.at_level(logging.INFO, logger="test.warm_up"):
        progress(0, 1000)
        for done in range(1, 4):
            clock.now += 6.0  # each word slower than the 5 s between lines
            progress(done, 1000)
    steps = [r.getMessage() for r in caplog.records][1:]
    assert [s.split(" (")[0] for s in steps] == [f"warm-up: {n}/1000 words" for n in (1, 2, 3)]
    assert progress.snapshot() == {"done": 3, "total": 1000, "elapsed_s": 18.0, "eta_s": 5982.0}


def test_warm_up_progress_has_no_eta_before_the_first_word() -> None:
    clock = StepClock()
    progress = WarmUpProgress(clock=clock)
    progress(0, 66)
    clock.now += 2.0
    assert progress.snapshot() == {"done": 0, "total": 66, "elapsed_s": 2.0, "eta_s": None}


@pytest.mark.slow
def test_cold_server_reports_warm_up_progress_in_readyz_and_log(tmp_path: Path) -> None:
    """A real server on an empty cache dir: the tiny model's 66 ensembles take long enough to
    poll ``/readyz`` while they are computed."""
    cache_dir = tmp_path / "cold-cache"
    cache_dir.mkdir()
    server = ServerProcess(cache_dir, args=("--log-level", "info"), log_path=tmp_path / "log")
    server.start(wait=False)
    bodies: list[dict] = []
    try:
        with server.http() as client:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                assert server.process is not None and server.process.poll() is None, server.log()
                try:
                    response = client.get("/readyz")
                except httpx.TransportError:  # not listening yet
                    time.sleep(0.05)
                    continue
                if response.status_code == 200:
                    break
                assert response.status_code == 503
                bodies.append(response.json()["error"])
                time.sleep(0.05)
            else:
                raise AssertionError(f"never ready:\n{server.log_tail()}")
    finally:
        server.stop()
    warming = [b for b in bodies if "warm_up" in b["details"]]
    assert warming, bodies[-3:]
    partway = [b for b in warming if 0 < b["details"]["warm_up"]["done"] < 66]
    assert partway, warming[-3:]
    body = partway[-1]
    assert body["code"] == "not_ready"
    assert body["details"]["warm_up"]["total"] == 66
    assert body["details"]["warm_up"]["eta_s"] >= 0
    assert re.search(r"warming up the text-feature cache: \d+/66 vocabulary words", body["message"])
    log = server.log()
    assert "warm-up: computing the text ensembles of 66 vocabulary words" in log
    assert re.search(r"warm-up: \d+/66 words \(\d+%\), about \d+ s left", log), log
    # one 503 per poll answered, none of them an INFO line
    assert len(bodies) > 3
    assert "/readyz -> 503" not in log, log
