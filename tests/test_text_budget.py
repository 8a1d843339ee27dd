"""The budget of new text encodings across requests (issue 26 item 5), on a fake clock."""

from __future__ import annotations

import pytest

from reward_service.api.errors import STATUS_BY_CODE, retry_after
from reward_service.errors import RateLimitedError
from reward_service.text.budget import MAX_CLIENTS, TextBudget


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_text_budget_refuses_past_the_rate_and_refills() -> None:
    clock = FakeClock()
    budget = TextBudget(60, clock)  # one per second, bursts of 60
    budget.take(16)
    budget.take(16)
    budget.take(16)
    with pytest.raises(RateLimitedError) as refused:
        budget.take(16)  # 12 left
    assert refused.value.retry_after_s == pytest.approx(4.0)
    assert refused.value.details == {"new": 16, "left": 12, "max": 60}
    assert "limits.max_new_texts_per_minute" in refused.value.message
    assert STATUS_BY_CODE[refused.value.code] == 429
    assert retry_after(refused.value.code, refused.value.retry_after_s) == "4"
    clock.now += 4.0
    budget.take(16)  # refilled: 12 + 4
    clock.now += 3600
    budget.take(60)  # never more than the burst
    with pytest.raises(RateLimitedError):
        budget.take(1)
    budget.take(0)  # a request that encodes nothing is never refused


def test_text_budget_is_per_client_and_bounded() -> None:
    clock = FakeClock()
    budget = TextBudget(10, clock)
    budget.take(10, "a")
    with pytest.raises(RateLimitedError):
        budget.take(1, "a")
    budget.take(10, "b")  # another key has its own budget
    budget.take(10)  # and so do callers without one
    for index in range(2 * MAX_CLIENTS):
        budget.take(1, f"client-{index}")
    assert len(budget.buckets) == MAX_CLIENTS
