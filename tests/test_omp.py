"""``serve`` shortens the spin of torch's OpenMP workers (``reward_service/server/omp.py``).

libgomp reads its wait settings once, when torch loads it: the policy is only real if nothing
``serve`` runs before setting it has imported torch, which a fresh interpreter checks here."""

from __future__ import annotations

import subprocess
import sys

import pytest

from reward_service.server.omp import POLICIES, omp_wait_policy
from tests.paths import REPO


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
    assert omp_wait_policy("short-spin", environ := {}) == {}
    assert environ == {}  # it would not apply: libgomp has read its settings


@pytest.mark.slow  # a fresh interpreter
def test_serve_sets_the_policy_before_anything_imports_torch():
    """The CLI parses its settings and reaches the policy without torch loaded (then it loads
    the model): run up to that point in a fresh interpreter."""
    script = (
        "import sys\n"
        "from reward_service.cli import build_parser, settings_from_args\n"
        "from reward_service.server.listen_check import check_listen_address\n"
        "from reward_service.server.omp import omp_wait_policy\n"
        "args = build_parser().parse_args(['serve', '--checkpoint', 'synthetic:0'])\n"
        "settings = settings_from_args(args)\n"
        "print(omp_wait_policy(settings.omp_wait_policy, {}), 'torch' in sys.modules)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "{'GOMP_SPINCOUNT': '10000'} False"
