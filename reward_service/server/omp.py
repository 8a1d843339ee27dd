"""How long torch's OpenMP workers spin between ops (``serve``'s ``--omp-wait-policy``).

With libgomp's defaults a worker thread busy-waits after every parallel region for the next one,
for up to 300 000 spins, then sleeps. Inside one forward the next op comes within microseconds,
but between requests, and while a request is received, parsed and answered, no op comes, and the
spinning workers hold cores that the service's event loop, the client and, on a machine an RL
loop shares, its envs and trainer need. ``bench/omp_wait.py`` measures the policies in
alternating rounds, quiet and under load:

* ``short-spin`` (the default): ``GOMP_SPINCOUNT=10000``, a spin long enough for the gaps inside
  a forward, then sleep;
* ``passive``: ``OMP_WAIT_POLICY=PASSIVE``, sleep at once (each op then wakes its workers);
* ``libgomp``: libgomp's own defaults.

A policy or spin count set in the environment is kept, whichever setting is chosen. libgomp reads
them once, when torch loads it, so this runs before ``serve`` imports torch
(``tests/test_omp.py`` checks that nothing before it has).
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import MutableMapping

log = logging.getLogger("reward_service")

VARIABLES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")
"""What libgomp reads for its wait: the standard policy and its own spin count."""

POLICIES: dict[str, dict[str, str]] = {
    "short-spin": {"GOMP_SPINCOUNT": "10000"},
    "passive": {"OMP_WAIT_POLICY": "PASSIVE"},
    "libgomp": {},
}


def omp_wait_policy(
    policy: str = "short-spin", environ: MutableMapping[str, str] = os.environ
) -> dict[str, str] | None:
    """Set ``policy``'s variables (:data:`POLICIES`) unless the environment sets either of
    :data:`VARIABLES`; returns those that apply (:func:`log_omp_wait` says which). Once torch is
    loaded nothing set here would apply, so nothing is set: ``None``."""
    if "torch" in sys.modules:
        return None
    if not any(name in environ for name in VARIABLES):
        environ.update(POLICIES[policy])
    return {name: environ[name] for name in VARIABLES if name in environ}


def log_omp_wait(applied: dict[str, str] | None) -> None:
    """One startup line naming the wait that applies (a warning if none could be set). ``serve``
    logs it only once the checkpoint check has passed, so that a refused start stays the one
    line that names the fix."""
    if applied is None:
        log.warning("torch was loaded before the OpenMP wait was set: libgomp's is used")
        return
    described = " ".join(f"{name}={value}" for name, value in applied.items())
    log.info("torch's OpenMP workers between ops: %s", described or "libgomp's defaults")
