"""The project's nginx config in front of two real replicas: a replica dies mid-run and the
client (with retries) sees no failed call."""

from __future__ import annotations

import os
import shutil
import signal

import numpy as np
import pytest

from reward_client import RetryPolicy, RewardClient
from tests.conftest import read_frame
from tests.servers import NginxProcess, ServerProcess, nginx_binary

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def nginx_available() -> None:
    if shutil.which(nginx_binary()) is None and not os.path.exists(nginx_binary()):
        if os.environ.get("CI"):
            pytest.fail("nginx is not installed; .ci/run installs it (apt-get install nginx-light)")
        pytest.skip("nginx is not installed (apt-get install nginx-light)")


def test_nginx_balances_and_survives_a_replica_killed_mid_run(
    nginx_available, tmp_path, warm_cache_dir
):
    frames = np.stack([read_frame("pig_hunt/000.png"), read_frame("cow_hunt/040.png")])
    cache = warm_cache_dir  # both replicas warm up from disk
    with ServerProcess(cache) as first, ServerProcess(cache) as second:
        proxy = NginxProcess(
            tmp_path / "nginx", [f"127.0.0.1:{first.port}", f"127.0.0.1:{second.port}"]
        )
        proxy.start()
        try:
            retry = RetryPolicy(max_attempts=8, backoff_s=0.05, max_backoff_s=0.5)
            with RewardClient(proxy.url, retry=retry) as client, RewardClient(first.url) as direct:
                expected = direct.rewards(frames, targets=["cow", "pig"])
                served = []
                for step in range(60):
                    if step == 20:
                        first.stop(signal.SIGKILL)  # abrupt: no drain
                    result = client.rewards(frames, targets=["cow", "pig"])
                    np.testing.assert_allclose(result.rewards, expected.rewards, atol=1e-6)
                    served.append(result.targets)
                assert len(served) == 60
        finally:
            proxy.stop()
    lines = [
        line
        for line in (tmp_path / "nginx" / "access.log").read_text().splitlines()
        if line.startswith("POST /v1/rewards")
    ]
    assert len(lines) == 60 and all(" 200 " in line for line in lines)
    before, after = lines[:20], lines[20:]
    assert {f"127.0.0.1:{first.port}", f"127.0.0.1:{second.port}"} <= {
        line.split()[-1] for line in before
    }, "round-robin over both replicas"
    assert any(f"127.0.0.1:{first.port}," in line for line in after), "a failover happened"
    assert all(line.endswith(f"127.0.0.1:{second.port}") for line in after[-10:])


def test_nginx_body_limit_matches_the_service(nginx_available, tmp_path, warm_cache_dir):
    cache = warm_cache_dir
    with ServerProcess(cache) as server:
        proxy = NginxProcess(tmp_path / "nginx", [f"127.0.0.1:{server.port}"], max_body="1k")
        proxy.start()
        try:
            import httpx

            response = httpx.post(
                proxy.url + "/v1/rewards",
                content=b"x" * 4096,
                headers={"content-type": "application/json"},
            )
            assert response.status_code == 413
        finally:
            proxy.stop()
