"""The repository keeps its promises: README commands and examples, generated docs, layering."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys

import pytest

from reward_service.cli import settings_table
from tests.markdown import anchors, code_blocks, holding, markdown_files, relative_links
from tests.servers import REPO, ServerProcess

README = (REPO / "README.md").read_text()
GUIDE_MAX_LINES = 350  # the README is a guide; reference material lives in docs/*.md


def test_repo_ci_runs_exactly_the_readme_test_command():
    found = re.search(r"Test command \(CI runs exactly this\):\n\n```bash\n(.*?)```", README, re.S)
    assert found, "README.md must keep 'Test command (CI runs exactly this):' and its bash block"
    readme_command = found.group(1).strip()
    ci_lines = [
        line.strip()
        for line in (REPO / ".ci/run").read_text().splitlines()
        if line.strip() and not line.strip().startswith("#")
    ]
    assert ci_lines[-1] == readme_command


def test_repo_extras_installs_keep_the_cpu_torch_as_the_readme_says():
    """Issue #27: the openclip extra's torchvision replaced the CPU torch with a CUDA build.
    The README installs extras through constraints-cpu.txt, CI does the same (no torch pin of
    its own that would hide a broken route) and then checks the torch it got."""
    constraints = dict(
        line.split("#")[0].strip().split("==")
        for line in (REPO / "constraints-cpu.txt").read_text().splitlines()
        if line.split("#")[0].strip()
    )
    torch_pin = re.search(r"pip install torch==(\S+)", README).group(1)  # the README's install
    assert constraints["torch"] == f"{torch_pin}+cpu" and "torchvision" in constraints
    openclip_installs = re.findall(r"pip install [^`\n]*\[[^\]]*openclip[^`\n]*", README)
    assert openclip_installs, "the README no longer says how to install the openclip extra"
    for command in openclip_installs:
        assert "-c constraints-cpu.txt" in command, command
    ci = [line.strip() for line in (REPO / ".ci/run").read_text().splitlines()]
    installs = [i for i, line in enumerate(ci) if line.startswith("pip install") and "-e" in line]
    assert installs and all("-c constraints-cpu.txt" in ci[i] for i in installs), installs
    assert not any("torch==" in ci[i] for i in installs)
    check = ci.index(".ci/check-cpu-torch  # fails CI if any install above replaced the CPU torch")
    assert check > max(installs)


def test_repo_readme_settings_table_is_generated_from_the_settings():
    page = holding("<!-- settings-table:start -->")
    text = page.read_text()
    table = text.split("<!-- settings-table:start -->\n")[1].split("<!-- settings-table:end -->")[0]
    assert table == settings_table(), f"run `reward-service settings` and paste it into {page}"


def test_repo_readme_stays_a_guide_with_its_task_table():
    """Short, with the "I want X → run Y" table that sends a reader to the right page."""
    lines = README.splitlines()
    assert len(lines) <= GUIDE_MAX_LINES, f"README.md: {len(lines)} lines; move reference to docs/"
    assert "| I want to | run or read |" in README, "README.md lost its task table"
    pages = {f"docs/{page.name}" for page in markdown_files() if page.parent.name == "docs"}
    linked = {target.split("#")[0] for target in relative_links(REPO / "README.md")}
    assert pages <= linked, f"docs pages the README never links to: {sorted(pages - linked)}"


@pytest.mark.parametrize(
    "page", markdown_files(), ids=lambda page: page.relative_to(REPO).as_posix()
)
def test_repo_markdown_relative_links_point_at_files_and_headings_that_exist(page):
    broken = []
    for target in relative_links(page):
        path, _, anchor = target.partition("#")
        linked = (page.parent / path).resolve() if path else page
        if not linked.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and linked.suffix == ".md" and anchor not in anchors(linked):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{page.relative_to(REPO)}: broken links {broken}"


def test_repo_layering_fastapi_only_in_api_and_app_and_models_know_no_http():
    package = REPO / "reward_service"
    for path in package.rglob("*.py"):
        relative = path.relative_to(package).as_posix()
        imported = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                imported.add(("." * node.level) + (node.module or ""))
        roots = {name.lstrip(".").split(".")[0] for name in imported}
        if not (relative.startswith("api/") or relative == "app.py"):
            assert not roots & {"fastapi", "starlette"}, f"{relative} imports the web framework"
        if relative.startswith(("models/", "rewards/", "targets/")):
            assert not any(
                name.lstrip(".").startswith(("api", "app", "serving", "server", "tools", "engine"))
                for name in imported
            ), f"{relative} imports an upper layer"
        if relative not in ("config.py",):
            assert "os.environ" not in path.read_text(), f"{relative} reads the environment"


@pytest.mark.slow
def test_repo_readme_in_process_example_runs(full_engine, full_cache_dir, tmp_path):
    """The example verbatim, as a user's second run: its default text cache
    (``~/.cache/reward-service/text``, under a private HOME) holds the vocabulary features of the
    same full-size ``synthetic:0`` weights, computed once by ``full_engine`` (the golden tests
    already need them). Cold computation is the text-cache tests' job; this one proves the
    example runs and prints what the README says, and no longer writes into the real home."""
    example = next(block for block in code_blocks("python") if "RewardEngine.from_" in block)
    full_engine.warm_up()
    (tmp_path / ".cache").mkdir()
    (tmp_path / ".cache" / "reward-service").symlink_to(full_cache_dir, target_is_directory=True)
    result = subprocess.run(
        [sys.executable, "-c", example],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "HOME": str(tmp_path)},
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "(4,) (4, 10, 16) cow"
    assert "text ensemble" not in result.stderr  # read from disk, as a second run would


@pytest.mark.slow
def test_repo_readme_client_and_curl_examples_run_against_a_server(
    tiny_engine, tiny_cache_dir, tmp_path
):
    client_example = next(block for block in code_blocks("python") if "RewardClient(" in block)
    curl_example = next(block for block in code_blocks("bash") if "base64 -w0" in block)
    # tiny_engine filled the shared text cache: the server warms up from disk
    with ServerProcess(tiny_cache_dir, log_path=tmp_path / "server.log") as server:
        port = str(server.port)
        python = client_example.replace("127.0.0.1:8000", f"127.0.0.1:{port}")
        result = subprocess.run(
            [sys.executable, "-c", python], cwd=REPO, capture_output=True, text=True, timeout=120
        )
        assert result.returncode == 0, result.stderr
        assert result.stdout.strip() == "(4,) (4, 10, 16) True"
        shell = curl_example.replace("localhost:8000", f"127.0.0.1:{port}").replace(
            "/tmp/req.json", str(tmp_path / "req.json")
        )
        result = subprocess.run(
            ["bash", "-c", shell], cwd=REPO, capture_output=True, text=True, timeout=120
        )
        assert result.returncode == 0, result.stderr
        assert '"target":"cow"' in result.stdout and '"synthetic":true' in result.stdout


@pytest.mark.parametrize(
    "command",
    [
        ["ruff", "check", "."],
        ["ruff", "format", "--check", "."],
        pytest.param(["mypy", "reward_service", "client/reward_client"], marks=pytest.mark.slow),
    ],
    ids=["ruff-check", "ruff-format", "mypy"],
)
def test_repo_lint_format_and_types_are_clean(command):
    result = subprocess.run(
        [sys.executable, "-m", *command], cwd=REPO, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]


GENERATED_SECTIONS = ("bench.json", "openclip_backends.json", "learning.json")


@pytest.mark.parametrize("results", GENERATED_SECTIONS)
def test_repo_readme_performance_sections_are_rendered_from_the_committed_bench_runs(results):
    import json

    from bench.report import SECTIONS, link_prefix

    assert sorted(s.results for s in SECTIONS) == sorted(GENERATED_SECTIONS)  # none untested
    (section,) = [s for s in SECTIONS if s.results == results]
    report = json.loads((REPO / "docs/bench" / results).read_text())
    page = holding(section.start)  # README.md or the docs page the section moved to
    text = page.read_text().split(section.start, 1)[1].split(section.end, 1)[0]
    assert section.start + text == section.render(report, link_prefix(page)), (
        f"run `{section.command}`, copy bench/results/{results} (and any plot) to docs/bench/ "
        "and `python -m bench.report --results docs/bench/bench.json --write`"
    )


class FakeItem:
    """What ``tests.conftest.is_slow`` reads of a collected pytest item."""

    def __init__(
        self, nodeid: str, fixtures: tuple[str, ...] = (), api: str | None = None, function=None
    ):
        self.nodeid, self.fixturenames, self.function = nodeid, list(fixtures), function
        self.fspath = REPO / nodeid.split("::")[0]
        self.callspec = None if api is None else type("CallSpec", (), {"params": {"api": api}})

    def get_closest_marker(self, name: str) -> None:
        return None


def starts_a_server(tmp_path):
    with ServerProcess(tmp_path):
        pass


def is_plain():
    assert sum([1, 2]) == 3


@pytest.mark.parametrize(
    ("item", "slow"),
    [
        (FakeItem("tests/test_focal.py::test_kernel", ("tiny_engine",)), False),
        (FakeItem("tests/contract/test_api.py::test_rewards[asgi]", ("api",), "asgi"), False),
        (FakeItem("tests/contract/test_api.py::test_rewards[server]", ("api",), "server"), True),
        (FakeItem("tests/contract/test_api.py::test_stream", ("server_url",)), True),
        (FakeItem("tests/test_engine.py::test_full", ("full_engine",)), True),
        (FakeItem("tests/reliability/test_auth.py::test_keys"), True),
        (FakeItem("tests/e2e/test_uds.py::test_uds"), True),
        (FakeItem("tests/golden/test_golden_model.py::test_vision"), True),
        (FakeItem("tests/test_cli.py::test_cli_serve_bad_checkpoint_is_one_line[directory]"), True),
        (FakeItem("tests/test_cli.py::test_cli_serve_without_weights_explains"), False),
        (FakeItem("tests/test_x.py::test_serves", function=starts_a_server), True),
        (FakeItem("tests/test_x.py::test_plain", function=is_plain), False),
    ],
    ids=lambda value: value.nodeid if isinstance(value, FakeItem) else None,
)
def test_repo_fast_loop_leaves_out_processes_and_the_full_model(item, slow):
    """``-m "not slow"`` keeps unit tests and the in-process contract pass, nothing else."""
    from tests.conftest import is_slow

    assert is_slow(item) is slow
