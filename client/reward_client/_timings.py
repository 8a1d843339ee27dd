"""Rolling per-step timings, so a user can see where step time goes (env, request, server)."""

from __future__ import annotations

from collections import defaultdict, deque

import numpy as np


class RollingTimings:
    """The last ``window`` samples of each named duration (milliseconds)."""

    def __init__(self, window: int = 1000) -> None:
        if window < 1:
            raise ValueError("window must be >= 1")
        self.window = window
        self._samples: defaultdict[str, deque[float]] = defaultdict(lambda: deque(maxlen=window))

    def add(self, sample_ms: dict[str, float]) -> None:
        for name, value in sample_ms.items():
            self._samples[name].append(float(value))

    def summary(self) -> dict[str, dict[str, float]]:
        """``{name: {"count", "mean", "p50", "p95", "max"}}`` over the window."""
        out = {}
        for name, values in self._samples.items():
            array = np.fromiter(values, np.float64)
            out[name] = {
                "count": float(array.size),
                "mean": float(array.mean()),
                "p50": float(np.percentile(array, 50)),
                "p95": float(np.percentile(array, 95)),
                "max": float(array.max()),
            }
        return out
