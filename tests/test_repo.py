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
from tests.paths import REPO
from tests.servers import ServerProcess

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
        # settings come from config.py alone; server/omp.py only writes libgomp's variables,
        # which the C library reads when torch loads it (a setting of config.py says which)
        if relative not in ("config.py", "server/omp.py"):
            assert "os.environ" not in path.read_text(), f"{relative} reads the environment"


@pytest.mark.slow
def test_repo_readme_in_process_example_runs(full_engine, full_cache_dir, tmp_path):
    """The example verbatim, as a user's second run: its default text cache
    (``~/.cache/reward-service/text``, under a private HOME) holds the vocabulary features of the
    same full-size ``synthetic:0`` weights, computed once by ``full_engine`` (the golden tests
    already need them). Cold computation is the text-cache tests' job; this one proves the
    example runs and prints what the README says, and no longer writes into the real home."""
    example = next(block for block in code_blocks("python") if "from_checkpoint(" in block)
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
    curl_example = next(block for block in code_blocks("bash") if "/tmp/req.json" in block)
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


@pytest.mark.slow
@pytest.mark.parametrize(
    "command",
    [
        ["ruff", "check", "."],
        ["ruff", "format", "--check", "."],
        ["mypy", "reward_service", "client/reward_client"],
    ],
    ids=["ruff-check", "ruff-format", "mypy"],
)
def test_repo_lint_format_and_types_are_clean(command):
    result = subprocess.run(
        [sys.executable, "-m", *command], cwd=REPO, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]


GENERATED_SECTIONS = (
    "bench.json",
    "openclip_backends.json",
    "int8_candidates.json",
    "rl_loop.json",
    "http_floor.json",
    "omp_wait.json",
    "learning.json",
)


@pytest.mark.parametrize("results", GENERATED_SECTIONS)
def test_repo_readme_performance_sections_are_rendered_from_the_committed_bench_runs(results):
    from bench.report import SECTIONS, link_prefix

    assert sorted(s.results for s in SECTIONS) == sorted(GENERATED_SECTIONS)  # none untested
    (section,) = [s for s in SECTIONS if s.results == results]
    assert section.runs(REPO / "docs/bench"), f"no committed run of {section.command}"
    page = holding(section.start)  # README.md or the docs page the section moved to
    text = page.read_text().split(section.start, 1)[1].split(section.end, 1)[0]
    assert section.start + text == section.generated(REPO / "docs/bench", link_prefix(page)), (
        f"run `{section.command}`, then `python -m bench.report --add bench/results/{results} "
        "--write` (it files the run under its CPU kind in docs/bench/ and renders the docs)"
    )


def test_repo_speed_runs_of_each_cpu_kind_are_shown_side_by_side(tmp_path):
    """A run on another CPU kind joins the section under its own heading; none overwrites."""
    import json
    import shutil

    from bench.report import SECTIONS, add_run

    (section,) = [s for s in SECTIONS if s.results == "bench.json"]
    amx = REPO / "docs/bench/bench-amx.json"
    shutil.copyfile(amx, tmp_path / "bench-amx.json")
    fresh = tmp_path / "fresh" / "bench.json"
    fresh.parent.mkdir()
    report = json.loads(amx.read_text())
    report["machine"] = {**report["machine"], "cpu": "AMD EPYC", "cpu_kind": "avx2"}
    fresh.write_text(json.dumps(report))
    assert [p.name for p in add_run(fresh, tmp_path)] == ["bench-avx2.json"]
    text = section.generated(tmp_path, "bench")
    assert text is not None
    amx_at = text.index("### MineCLIP on CPUs with AMX")
    avx2_at = text.index("### MineCLIP on AVX2 CPUs")
    assert amx_at < avx2_at
    assert "(bench/bench-amx.json)" in text[amx_at:avx2_at]
    assert "AMD EPYC" in text[avx2_at:] and "(bench/bench-avx2.json)" in text[avx2_at:]
    unrecorded = tmp_path / "old" / "bench.json"  # a run from before reports named their CPU
    unrecorded.parent.mkdir()
    unrecorded.write_text(json.dumps({**report, "machine": {"threads": 2}}))
    with pytest.raises(ValueError, match="records no CPU kind"):
        add_run(unrecorded, tmp_path)


class FakeItem:
    """What ``tests.conftest.slow_reason`` reads of a collected pytest item: its path, fixtures
    (name → the fixture's function), ``api`` parameter, test function and ``slow`` mark."""

    def __init__(
        self, nodeid: str, fixtures=None, api: str | None = None, function=None, marked=False
    ):
        fixtures = fixtures or {}
        self.nodeid, self.function, self.marked = nodeid, function, marked
        self.fixturenames = list(fixtures)
        definitions = {name: [FakeFixtureDef(func)] for name, func in fixtures.items()}
        self._fixtureinfo = type("FixtureInfo", (), {"name2fixturedefs": definitions})
        self.fspath = REPO / nodeid.split("::")[0]
        self.callspec = None if api is None else type("CallSpec", (), {"params": {"api": api}})

    def get_closest_marker(self, name: str):
        return pytest.mark.slow.mark if self.marked and name == "slow" else None


class FakeFixtureDef:
    def __init__(self, func) -> None:
        self.func = func


def starts_a_server(tmp_path):
    with ServerProcess(tmp_path):
        pass


def is_plain():
    assert sum([1, 2]) == 3


CONTRACT = "tests/contract/test_api.py"


@pytest.mark.parametrize(
    ("item", "slow"),
    [
        (FakeItem("tests/test_focal.py::test_kernel", {"tiny_engine": is_plain}), False),
        (FakeItem(f"{CONTRACT}::test_rewards[asgi]", {"api": is_plain}, "asgi"), False),
        (FakeItem(f"{CONTRACT}::test_rewards[server]", {"api": is_plain}, "server"), True),
        (FakeItem(f"{CONTRACT}::test_stream", {"server_url": starts_a_server}), True),
        (FakeItem("tests/test_engine.py::test_full", {"full_engine": is_plain}), True),
        (FakeItem("tests/reliability/test_auth.py::test_keys"), True),
        (FakeItem("tests/e2e/test_uds.py::test_uds"), True),
        (FakeItem("tests/golden/test_golden_model.py::test_vision"), True),
        (FakeItem("tests/test_x.py::test_serves", function=starts_a_server), True),
        (FakeItem("tests/test_x.py::test_plain", function=is_plain), False),
    ],
    ids=lambda value: value.nodeid if isinstance(value, FakeItem) else None,
)
def test_repo_slow_lint_sees_processes_the_full_model_and_the_slow_suites(item, slow):
    """What ``-m "not slow"`` must leave out: a real process, the full-size model, the real
    server half of ``api``, the all-slow suites; unit tests and the in-process pass stay."""
    from tests.conftest import slow_reason

    assert (slow_reason(item) is not None) is slow


def test_repo_slow_lint_names_only_the_unmarked_slow_tests():
    """Collection fails with this list: a process-starting test without the mark is named; the
    same test marked slow, a marked suite test and a plain test are not."""
    from tests.conftest import PROCESS_MARKERS, unmarked_slow

    items = [
        FakeItem("tests/test_x.py::test_serves", function=starts_a_server),
        FakeItem("tests/test_x.py::test_serves_marked", function=starts_a_server, marked=True),
        FakeItem("tests/test_x.py::test_plain", function=is_plain),
        FakeItem("tests/e2e/test_uds.py::test_uds", marked=True),
    ]
    # the marker is not spelled out: this test's own source would then call it slow
    reason = f"starts a process ({PROCESS_MARKERS[0]!r} in its code or a fixture's)"
    assert unmarked_slow(items) == [f"tests/test_x.py::test_serves: {reason}"]
