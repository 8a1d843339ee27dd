"""The import graph keeps the promises of docs/architecture.md.

Static checks walk every module's ``import`` statements (resolved to absolute module names);
runtime checks import an entry point in a fresh interpreter and look at ``sys.modules``, which
also catches what a module pulls in indirectly.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from tests.paths import REPO

PACKAGE = REPO / "reward_service"
CLIENT = REPO / "client" / "reward_client"


def module_name(path: Path) -> str:
    """``.../reward_service/models/checkpoint.py`` → ``reward_service.models.checkpoint``."""
    root = CLIENT.parent if path.is_relative_to(CLIENT) else REPO
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> list[tuple[str, bool, int]]:
    """Every module ``path`` imports as (absolute name, written relatively, line)."""
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(alias.name, False, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            name = ".".join([*base, *([node.module] if node.module else [])])
            found.append((name, node.level > 0, node.lineno))
            # `from . import fetch` names a module too
            found += [(f"{name}.{alias.name}", node.level > 0, node.lineno) for alias in node.names]
    return found


def modules(root: Path) -> list[Path]:
    return sorted(root.rglob("*.py"))


SENTINEL = "--- sys.modules ---"


def loaded_after(code: str) -> set[str]:
    """Top-level and ``reward_service.*`` module names loaded by ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport sys\nprint('{SENTINEL}', *sys.modules)"
    result = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-3000:]
    names = result.stdout.rsplit(SENTINEL, 1)[1].split()
    return {name for name in names if "." not in name or "reward_service" in name}


def test_repo_layering_models_do_not_import_the_downloader():
    """Loading a checkpoint needs its md5, not the HTTP client that fetches one."""
    downloader = {"reward_service.weights.fetch", "reward_service.weights.drive_page", "httpx"}
    for path in modules(PACKAGE / "models"):
        for name, _, line in imports(path):
            assert not any(name == d or name.startswith(d + ".") for d in downloader), (
                f"{path.relative_to(REPO)}:{line} imports {name}"
            )


def test_repo_layering_the_client_imports_nothing_from_the_server():
    """Trainers install the client without torch or the server (they share only the wire)."""
    forbidden = {"reward_service", "fastapi", "starlette", "torch", "uvicorn"}
    for path in modules(CLIENT):
        for name, _, line in imports(path):
            assert name.split(".")[0] not in forbidden, (
                f"{path.relative_to(REPO)}:{line} imports {name}"
            )


@pytest.mark.parametrize("root", [PACKAGE, CLIENT], ids=["reward_service", "reward_client"])
def test_repo_layering_a_package_imports_its_own_modules_relatively(root):
    """The rule the code follows: ``from .errors import X``, never ``from reward_service...``
    inside reward_service (nor ``reward_client`` inside the client); a module reads the same
    wherever the package is vendored or renamed."""
    for path in modules(root):
        for name, relative, line in imports(path):
            assert relative or name.split(".")[0] != root.name, (
                f"{path.relative_to(REPO)}:{line} imports {name} absolutely"
            )


@pytest.mark.parametrize("root", [PACKAGE, REPO / "bench"], ids=["reward_service", "bench"])
def test_repo_layering_the_package_and_bench_do_not_import_the_tests(root):
    """Importing ``tests.*`` runs the suite's import-time set-up (torch threads) and ties a tool
    to the test layout; what both need lives in the package (``reward_service.testing``)."""
    for path in modules(root):
        for name, _, line in imports(path):
            assert name.split(".")[0] != "tests", f"{path.relative_to(REPO)}:{line} imports {name}"


def test_repo_layering_the_package_root_loads_without_torch():
    loaded = loaded_after("import reward_service\nassert reward_service.__version__")
    assert "torch" not in loaded and "reward_service.engine" not in loaded


def test_repo_layering_the_package_root_still_exports_the_engine():
    import reward_service
    from reward_service import engine, errors

    assert reward_service.RewardEngine is engine.RewardEngine
    assert reward_service.RewardServiceError is errors.RewardServiceError
    assert set(reward_service.__all__) <= set(dir(reward_service))
    with pytest.raises(AttributeError, match="no attribute 'Nothing'"):
        reward_service.Nothing  # noqa: B018


@pytest.mark.parametrize(
    "code",
    [
        "import reward_service.config",
        "import reward_service.errors",
        "import reward_service.serving.batching",
        "import reward_service.testing",
        "import contextlib\nfrom reward_service.cli import main\n"
        "with contextlib.suppress(SystemExit):\n    main(['--help'])",
    ],
    ids=["config", "errors", "batching", "testing", "cli-help"],
)
def test_repo_layering_light_entry_points_do_not_load_torch(code):
    """Settings, errors, the batcher and ``reward-service --help`` answer in a fraction of a
    second: torch (and the downloader's httpx) load only when a model or a server is needed
    (``reward_service.testing`` is the one that starts servers: httpx is its job); the general
    target rules' lexicon (lemminflect) only when they first resolve."""
    loaded = loaded_after(code)
    assert "torch" not in loaded, f"`{code}` loads torch"
    assert "lemminflect" not in loaded, f"`{code}` loads lemminflect"
    if "testing" not in code:
        assert "httpx" not in loaded, f"`{code}` loads httpx"


def test_repo_layering_the_settings_do_not_import_the_downloader():
    """``config.py`` knows where the official weights live and where they come from
    (``options.py``), not how they are fetched."""
    downloader = {
        "reward_service.weights.fetch",
        "reward_service.weights.drive_page",
        "httpx",
        "tqdm",
    }
    imported = {name for name, _, _ in imports(PACKAGE / "config.py")}
    assert not imported & downloader, sorted(imported & downloader)
    assert not loaded_after("import reward_service.config") & downloader


def test_repo_layering_the_engine_loads_neither_httpx_nor_the_settings():
    """The in-process API (RL code, ``relabel``) is below the server: it needs no HTTP client
    (the LLM resolver's loads when one is configured) and no ``Settings``."""
    loaded = loaded_after("import reward_service.engine")
    assert "reward_service.engine" in loaded
    assert not loaded & {"httpx", "reward_service.config"}, sorted(
        loaded & {"httpx", "reward_service.config"}
    )


def test_repo_layering_the_client_loads_without_torch_or_the_server():
    """Every client module but ``sb3`` (Stable-Baselines3 itself brings torch)."""
    loaded = loaded_after(
        "import importlib, pkgutil, reward_client\n"
        "for module in pkgutil.walk_packages(reward_client.__path__, 'reward_client.'):\n"
        "    if module.name != 'reward_client.sb3':\n"
        "        importlib.import_module(module.name)"
    )
    assert "reward_client" in loaded
    assert not loaded & {"torch", "reward_service", "fastapi", "starlette"}, sorted(loaded)


# The layer packages of docs/architecture.md ("The layers"): what each must never import,
# lazily or under TYPE_CHECKING included (a name here is a package or a root module).
UPPER = {"app", "cli", "ray"}
LAYER_RULES = {
    # the process around the app: uvicorn plumbing, no model and no offline command
    "server": {"tools", "weights", "engine", "backends", "models", "serving"},
    # HTTP translation: not the process plumbing nor the commands
    "api": UPPER | {"server", "tools", "weights"},
    # the service knows no HTTP and no offline command
    "serving": UPPER | {"api", "server", "tools", "weights"},
    # below the engine and the backends (MineCLIP's reads its vocabulary from here)
    "text": UPPER | {"api", "server", "serving", "engine", "backends", "tools", "weights"},
    # fetching weights needs the md5 (models.digest), nothing that serves or scores
    "weights": UPPER | {"api", "server", "serving", "engine", "backends", "text", "tools"},
    # offline commands score in process (the engine), never through the server's layers
    "tools": {"api", "server", "serving", "ray"},
}


def package_of(name: str) -> str | None:
    """``reward_service.text.cache`` → ``text``; ``reward_service.app`` → ``app``."""
    parts = name.split(".")
    return parts[1] if parts[0] == "reward_service" and len(parts) > 1 else None


@pytest.mark.parametrize("layer", sorted(LAYER_RULES))
def test_repo_layering_each_layer_package_imports_only_downwards(layer):
    """A layer imports what is below it: e.g. a ``RewardService`` that imported ``api/`` would
    tie the in-process Ray replica to FastAPI, and ``text/`` importing the engine would make
    the backends (which read their vocabulary from ``text/``) a cycle."""
    forbidden = LAYER_RULES[layer]
    for path in modules(PACKAGE / layer):
        for name, _, line in imports(path):
            assert package_of(name) not in forbidden, (
                f"{path.relative_to(REPO)}:{line} imports {name} (above {layer}/)"
            )


def import_time_lines(node: ast.AST) -> set[int]:
    """The lines of the imports that run when the module is imported (none in a function)."""
    lines = set()
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
            continue  # runs when called
        if isinstance(child, ast.Import | ast.ImportFrom):
            lines.add(child.lineno)
        lines |= import_time_lines(child)
    return lines


def test_repo_layering_tools_and_weights_are_only_the_cli_s_and_only_when_run():
    """``tools/`` (inspect, relabel) and ``weights/`` (fetch, import, with httpx and tqdm) are
    subcommands: only ``cli.py`` imports them, inside the command that runs them, so neither
    ``reward-service serve`` nor ``--help`` pays for them."""
    commands = {"tools", "weights"}
    for path in modules(PACKAGE):
        home = package_of(module_name(path))
        for name, _, line in imports(path):
            if package_of(name) in commands and package_of(name) != home:
                assert path == PACKAGE / "cli.py", f"{path.relative_to(REPO)}:{line} imports {name}"
    cli = PACKAGE / "cli.py"
    at_import = import_time_lines(ast.parse(cli.read_text()))
    eager = [
        f"{name} (line {line})"
        for name, _, line in imports(cli)
        if line in at_import and package_of(name) in commands
    ]
    assert not eager, f"cli.py imports {eager} at import time"


ROOT_MODULES = {
    # public entry points: `reward-service`, the uvicorn factory, the in-process API
    "cli",
    "cli_parser",
    "app",
    "engine",
    # leaves every layer uses
    "config",
    "errors",
    "options",
    "frames",
    "overlay",
    # the ServerProcess that tests, bench and evaluate start servers with
    "testing",
}


def test_repo_layering_the_root_holds_only_entry_points_and_leaves():
    """The tree shows the layers: a new module goes into the package of its layer
    (docs/architecture.md), or here with the reason it is an entry point or a leaf."""
    root = {path.stem for path in PACKAGE.glob("*.py")} - {"__init__"}
    assert root == ROOT_MODULES, (
        f"new: {sorted(root - ROOT_MODULES)}, gone: {sorted(ROOT_MODULES - root)}"
    )


def test_repo_layering_the_server_loads_no_tools_and_no_downloader():
    """What ``reward-service serve`` imports (the app, the service, the server plumbing) in a
    fresh interpreter: neither ``tools/`` nor ``weights/``, nor indirectly."""
    loaded = loaded_after(
        "import reward_service.app, reward_service.serving.service\n"
        "import reward_service.server.connections, reward_service.server.listen_check\n"
        "import reward_service.server.startup_errors"
    )
    assert "reward_service.serving.service" in loaded
    commands = {name for name in loaded if package_of(name) in {"tools", "weights"}}
    assert not commands, sorted(commands)
