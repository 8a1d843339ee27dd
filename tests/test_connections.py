"""RepeatedLogFilter: one record per message per window, a count after it, bounded memory."""

from __future__ import annotations

import logging
import time

from reward_service.server.connections import RepeatedLogFilter


def record(msg: str, name: str = "uvicorn.error") -> logging.LogRecord:
    return logging.LogRecord(name, logging.WARNING, __file__, 1, msg, None, None)


def test_connections_log_filter_passes_once_per_window_then_counts() -> None:
    flood_filter = RepeatedLogFilter(window_s=0.2)
    passed = [flood_filter.filter(record("Invalid HTTP request received.")) for _ in range(50)]
    assert passed == [True] + [False] * 49
    assert flood_filter.filter(record("another message"))  # each message has its own window
    assert flood_filter.filter(record("Invalid HTTP request received.", name="asyncio"))
    time.sleep(0.25)  # longer than the window: the next repeat passes, with the count
    late = record("Invalid HTTP request received.")
    assert flood_filter.filter(late)
    assert late.getMessage().endswith("[49 more like this in the last 0.2 s]")


def test_connections_log_filter_tracks_a_bounded_number_of_messages() -> None:
    flood_filter = RepeatedLogFilter(window_s=60, max_templates=4)
    passed = [flood_filter.filter(record(f"socket fd={n} failed")) for n in range(100)]
    # four distinct messages, then every other one shares the last slot: one more passes
    assert passed.count(True) == 5
    assert len(flood_filter._seen) == 5
