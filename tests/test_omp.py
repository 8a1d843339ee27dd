"""``serve`` shortens the spin of torch's OpenMP workers (``reward_service/server/omp.py``).

libgomp reads its wait settings once, when torch loads it: the policy is only real if ``serve``
sets it before anything it runs has imported torch, which a real server's log shows here."""

from __future__ import annotations

import sys

import pytest

from reward_service.server.omp import POLICIES, log_omp_wait, omp_wait_policy
from reward_service.testing import ServerProcess


@pytest.mark.parametrize("policy", list(POLICIES))
def test_each_policy_sets_its_variables(monkeypatch, policy: str):
    monkeypatch.delitem(sys.modules, "torch")  # as in ``serve``'s process before the model
    assert omp_wait_policy(policy, environ := {}) == POLICIES[policy]
    assert environ == POLICIES[policy]


@pytest.mark.parametrize("variable", ["OMP_WAIT_POLICY", "GOMP_SPINCOUNT"])
def test_the_environments_wait_settings_win(monkeypatch, variable: str):
    monkeypatch.delitem(sys.modules, "torch")
    assert omp_wait_policy("short-spin", environ := {variable: "7"}) == {variable: "7"}
    assert environ == {variable: "7"}  # the user's choice is kept, nothing added


def test_nothing_is_set_once_torch_is_loaded():
    assert "torch" in sys.modules  # the test session has it
    assert omp_wait_policy("short-spin", environ := {}) is None  # log_omp_wait then warns
    assert environ == {}  # it would not apply: libgomp has read its settings


def test_the_startup_line_says_which_wait_applies_or_warns(caplog):
    with caplog.at_level("INFO", logger="reward_service"):
        log_omp_wait({"GOMP_SPINCOUNT": "10000"})
        log_omp_wait({})
        log_omp_wait(None)
    assert [(r.levelname, r.getMessage()) for r in caplog.records] == [
        ("INFO", "torch's OpenMP workers between ops: GOMP_SPINCOUNT=10000"),
        ("INFO", "torch's OpenMP workers between ops: libgomp's defaults"),
        ("WARNING", "torch was loaded before the OpenMP wait was set: libgomp's is used"),
    ]


@pytest.mark.slow  # a real server
def test_a_served_process_sets_the_policy_before_torch_loads(tmp_path):
    """``serve`` itself applies the setting, before anything it runs has loaded torch (else
    libgomp would have read its defaults and the line would say so): its startup log says
    which variables apply."""
    server = ServerProcess(tmp_path, args=("--log-level", "info"))  # after the default warning
    with server:
        log = server.log()
    assert "torch's OpenMP workers between ops: GOMP_SPINCOUNT=10000" in log, log[-2000:]
