"""``reward-service``: serve, score frames, fetch weights, write the OpenAPI contract.

Every :class:`~reward_service.config.Settings` field is a flag (``--batching-max-wait-ms``) and an
environment variable (``REWARD_SERVICE_BATCHING__MAX_WAIT_MS``); flags win. ``--help`` on each
command is the documentation.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import logging
import math
import re
import signal
import sys
import types
import typing
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from .cli_parser import SERVE_EXAMPLES, SERVE_USAGE, CommandParser
from .config import Settings
from .errors import RewardServiceError
from .options import RewardOptions, default_weights_path
from .overlay import MAP_SCALES

log = logging.getLogger("reward_service")


def _flag_type(field: FieldInfo) -> tuple[dict[str, Any], str]:
    """argparse kwargs for a settings field, and a metavar-ish type name for help."""
    annotation = field.annotation
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and len(args) == 1:
        annotation = args[0]
    if annotation is bool:
        return {"action": argparse.BooleanOptionalAction}, "bool"
    if typing.get_origin(annotation) is typing.Literal:
        return {"choices": [str(c) for c in typing.get_args(annotation)]}, "choice"
    return {"metavar": getattr(annotation, "__name__", "VALUE").upper()}, "value"


def settings_flags() -> list[tuple[str, tuple[str, ...], FieldInfo]]:
    """(flag, path in Settings, field) for every leaf setting."""
    flags: list[tuple[str, tuple[str, ...], FieldInfo]] = []
    for name, field in Settings.model_fields.items():
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            for sub, subfield in annotation.model_fields.items():
                flags.append((f"--{name}-{sub}".replace("_", "-"), (name, sub), subfield))
        else:
            flags.append((f"--{name}".replace("_", "-"), (name,), field))
    return flags


def env_name(path: tuple[str, ...]) -> str:
    return "REWARD_SERVICE_" + "__".join(path).upper()


def is_secret(field: FieldInfo) -> bool:
    """A field holding secrets (``SecretStr``, alone or in a list)."""
    return "SecretStr" in str(field.annotation)


SECRET_FLAG_NOTE = (
    "; refused as a flag (its value would be visible to every local user in `ps`): set the env var"
)


# Settings only a server reads: the offline commands (``score``, ``inspect``) hide them from
# their --help. Listed by exclusion so a new model setting reaches them without an edit here.
SERVER_ONLY_SETTINGS = (
    "host",
    "port",
    "uds",
    "shutdown_grace_s",
    "torch_threads",
    "decode_threads",
    "weights_urls",
    "batching",
    "auth",
    "connections",
)


def engine_settings() -> list[str]:
    """What ``score`` and ``inspect`` accept: every setting but the server's (of ``limits``
    only the text-cache size, which the engine reads)."""
    return [
        ".".join(path)
        for _, path, _ in settings_flags()
        if path[0] not in SERVER_ONLY_SETTINGS
        and (path[0] != "limits" or path[1] == "max_text_cache_bytes")
    ]


ENGINE_SETTINGS = tuple(engine_settings())


def add_settings_arguments(
    parser: argparse.ArgumentParser, only: Sequence[str] | None = None
) -> None:
    """One flag per setting; ``only`` keeps the named settings (``"llm"`` a whole section,
    ``"limits.max_text_cache_bytes"`` one field)."""
    group = parser.add_argument_group("settings (flag > environment variable > default)")
    for flag, path, field in settings_flags():
        if only is not None and path[0] not in only and ".".join(path) not in only:
            continue
        kwargs, _ = _flag_type(field)
        default = field.get_default(call_default_factory=True)
        shown = "(secret)" if "key" in path[-1] else default
        description = field.description or ""
        note = SECRET_FLAG_NOTE if is_secret(field) else ""
        help_text = f"{description} [env {env_name(path)}; default {shown}{note}]"
        group.add_argument(flag, dest="__".join(path), default=None, help=help_text, **kwargs)


def settings_from_args(args: argparse.Namespace) -> Settings:
    overrides: dict[str, Any] = {}
    for _, path, _ in settings_flags():
        value = getattr(args, "__".join(path), None)
        if value is None:
            continue
        target = overrides
        for part in path[:-1]:
            target = target.setdefault(part, {})
        target[path[-1]] = value
    return Settings(**overrides)


def secret_flag_error(args: argparse.Namespace) -> str | None:
    """Why a secret given as a flag is refused, or ``None``.

    A flag's value sits in the process's command line for its whole life, where every local
    user can read it (``ps``, ``/proc/PID/cmdline``). Scrubbing argv after parsing would still
    leave it readable between exec and the scrub (and in shell history and process
    accounting), so the keys are taken only from the environment or a file.
    """
    for flag, path, field in settings_flags():
        if is_secret(field) and getattr(args, "__".join(path), None) is not None:
            alternative = f"the environment variable {env_name(path)}"
            if path == ("auth", "api_keys"):
                alternative += " or --auth-api-keys-file"
            return (
                f"{flag} is refused: on the command line every local user can read it (ps, "
                f"/proc/PID/cmdline); use {alternative}"
            )
    return None


def add_reward_option_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per scoring option of :class:`~reward_service.options.RewardOptions`: its names,
    kernels and defaults come from the domain, its help from the wire schema's descriptions."""
    from .api.schemas import RewardOptionsModel

    hints = typing.get_type_hints(RewardOptions)
    for option in dataclasses.fields(RewardOptions):
        flag = "--" + option.name.replace("_", "-")
        hint = hints[option.name]
        help_text = RewardOptionsModel.model_fields[option.name].description
        if typing.get_origin(hint) is typing.Literal:
            # not argparse choices: the domain refuses an unknown name with its own message
            names = ", ".join(typing.get_args(hint))
            text = f"{help_text} (one of: {names})"
            parser.add_argument(flag, default=option.default, metavar="NAME", help=text)
        elif hint is bool:
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=option.default, help=help_text
            )
        elif float in typing.get_args(hint):
            parser.add_argument(flag, type=float, default=option.default, help=help_text)
        else:  # words
            parser.add_argument(
                flag, nargs="+", default=option.default, metavar="WORD", help=help_text
            )


def reward_option_values(args: argparse.Namespace) -> dict[str, Any]:
    """The scoring options parsed by :func:`add_reward_option_arguments` (keyword arguments of
    ``RewardEngine.rewards``)."""
    values: dict[str, Any] = {}
    for option in dataclasses.fields(RewardOptions):
        value = getattr(args, option.name)
        values[option.name] = tuple(value) if isinstance(value, list) else value
    return values


def configure_logging(level: str) -> None:
    logging.basicConfig(
        level=level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(  # its subcommands name their own unknown flags (cli_parser.py)
        prog="reward-service",
        description="COPL focal-reward service on MineCLIP or an OpenCLIP ViT "
        "(confidence maps + focal rewards).",
    )
    commands = parser.add_subparsers(dest="command", required=True)

    serve = commands.add_parser(
        "serve", help="run the HTTP service", usage=SERVE_USAGE, description=SERVE_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    add_settings_arguments(serve)

    score = commands.add_parser("score", help="score frame images and write overlay PNGs")
    score.add_argument("frames", nargs="+", type=Path, help="PNG/JPEG frames")
    task = score.add_mutually_exclusive_group(required=True)
    task.add_argument("--instruction", help='e.g. "hunt a cow"')
    task.add_argument("--target", help='e.g. "cow"')
    add_reward_option_arguments(score)
    score.add_argument("--out", type=Path, default=None, help="directory for overlay PNGs")
    score.add_argument(
        "--scale",
        choices=MAP_SCALES,
        default="absolute",
        help="overlay colours: absolute = probability 0-1; auto = each map's own min-max",
    )
    add_settings_arguments(score, only=ENGINE_SETTINGS)

    from .tools.relabel import add_arguments as add_relabel_arguments

    relabel = commands.add_parser(
        "relabel", help="score recorded episodes into reward files (resumable; --ray: Ray Data)"
    )
    add_relabel_arguments(relabel)
    add_reward_option_arguments(relabel)
    add_settings_arguments(relabel, only=(*ENGINE_SETTINGS, "batching.max_batch_frames"))

    inspect = commands.add_parser(
        "inspect", help="offline episode report: overlay GIF with reward curves, HTML, CSV"
    )
    inspect.add_argument(
        "episodes", nargs="+", type=Path,
        help="frame directories, videos/GIFs, .npz/.npy of uint8 [T,H,W,3], or images",
    )  # fmt: skip
    task = inspect.add_mutually_exclusive_group(required=True)
    task.add_argument("--instruction", help='e.g. "hunt a cow"')
    task.add_argument("--target", help='e.g. "cow"')
    add_reward_option_arguments(inspect)
    inspect.add_argument("--scale", choices=MAP_SCALES, default="absolute")
    inspect.add_argument("--max-frames", type=int, default=1024, help="per episode")
    inspect.add_argument("--out", type=Path, default=Path("inspect-reports"))
    add_settings_arguments(inspect, only=ENGINE_SETTINGS)

    from .grounding.command import add_arguments as add_grounding_arguments

    add_grounding_arguments(
        commands.add_parser(
            "train-grounding", help="train the ViZDoom demo grounding model (an OpenCLIP ViT)"
        )
    )

    openapi = commands.add_parser("openapi", help="write or check openapi.yaml")
    openapi.add_argument(
        "--output",
        type=Path,
        default=None,
        help="default: openapi.yaml at the root of the reward-service checkout you are in",
    )
    openapi.add_argument(
        "--check", action="store_true", help="exit 1 if the file differs from the app's schema"
    )

    from .labelled.record import add_arguments as add_record_arguments

    add_record_arguments(
        commands.add_parser("record-vizdoom", help="record labelled ViZDoom episodes (masks)")
    )

    from .evaluation.evaluate import add_arguments as add_evaluate_arguments

    add_evaluate_arguments(
        commands.add_parser("evaluate", help="score a service's maps on labelled episodes")
    )

    commands.add_parser("settings", help="print every setting as a Markdown table (for the README)")

    weights = commands.add_parser("weights", help="manage the official MineCLIP checkpoint")
    weights_commands = weights.add_subparsers(dest="weights_command", required=True)
    fetch = weights_commands.add_parser("fetch", help="download attn.pth into the cache")
    add_weights_destination_arguments(fetch)
    fetch.add_argument(
        "--url",
        action="append",
        default=None,
        help="a source (a mirror, an artifact store); repeat it to try several in order "
        "[default: REWARD_SERVICE_WEIGHTS_URLS, else the official Google Drive link]",
    )
    fetch.add_argument("--md5", default=None, help="expected md5; default: the official one")
    fetch.add_argument("--no-progress", action="store_true")
    imp = weights_commands.add_parser(
        "import", help="md5-verify a downloaded attn.pth and copy it atomically into the cache"
    )
    imp.add_argument("path", type=Path, help="the checkpoint file (e.g. ~/Downloads/attn.pth)")
    add_weights_destination_arguments(imp)
    imp.add_argument(
        "--allow-unknown-weights",
        action="store_true",
        default=None,
        help="import a file whose md5 is not the official one "
        "[env REWARD_SERVICE_ALLOW_UNKNOWN_WEIGHTS]",
    )
    imp.add_argument("--no-progress", action="store_true")
    return parser


def add_weights_destination_arguments(parser: argparse.ArgumentParser) -> None:
    """--dest / --cache-dir, shared by ``weights fetch`` and ``weights import``."""
    parser.add_argument(
        "--dest",
        type=Path,
        default=None,
        help="file to write (default: REWARD_SERVICE_CHECKPOINT "
        "if it is a path, else <cache_dir>/weights/attn.pth)",
    )
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="write <cache-dir>/weights/attn.pth"
    )


def draining_server_class() -> type:
    """uvicorn's Server, but readiness turns false the moment SIGTERM/SIGINT arrives.

    uvicorn stops accepting connections and waits for in-flight requests; draining the service
    also makes keep-alive clients and load balancers see 503 ``not_ready`` (so they move on)
    while queued work still finishes.
    """
    import uvicorn

    from .app import drain_app

    class DrainingServer(uvicorn.Server):
        def handle_exit(self, sig: int, frame: FrameType | None) -> None:
            if drain_app(self.config.app):
                log.info("signal %s: draining (readiness false, in-flight work finishes)", sig)
            super().handle_exit(sig, frame)

    return DrainingServer


@contextlib.contextmanager
def sigterm_drains(server: Any) -> Iterator[None]:
    """SIGTERM drains ``server`` and the process then exits 0, as process managers expect.

    uvicorn restores the SIGTERM handler it found and re-raises a captured SIGTERM after its
    graceful shutdown, so that handler decides the exit: Python's default one would kill the
    process with -15. Here it is the server's own ``handle_exit``, which also covers a SIGTERM
    that arrives before uvicorn has installed its handlers (the server then stops right after
    starting).
    """
    previous = signal.signal(signal.SIGTERM, server.handle_exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def cmd_serve(settings: Settings) -> int:
    from .server.listen_check import check_listen_address

    check_listen_address(settings.host, settings.port, settings.uds)  # before the model loads
    from .server.omp import log_omp_wait, omp_wait_policy

    omp_wait = omp_wait_policy(settings.omp_wait_policy)  # before torch loads libgomp (read once)
    import torch
    import uvicorn

    from .app import create_app
    from .backends.registry import backend_kind
    from .server.connections import ACCEPT_BACKLOG, bounded_protocol, install_repeated_log_filter
    from .server.startup_errors import StartupErrors

    # Fail now, in one line that names the fix, rather than as a lifespan traceback in uvicorn:
    # each backend checks its own checkpoint spec.
    backend_kind(settings.backend).check(settings)
    log_omp_wait(omp_wait)
    DrainingServer = draining_server_class()
    if settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)
    app = StartupErrors(create_app(settings))  # a failed weights load: one line, exit 2
    bind: dict[str, Any] = {"host": settings.host, "port": settings.port}
    if settings.uds:
        bind = {"uds": str(settings.uds)}
    config = uvicorn.Config(
        app,
        **bind,
        log_level=settings.log_level,
        timeout_graceful_shutdown=int(settings.shutdown_grace_s),
        access_log=settings.log_level == "debug",
        http=bounded_protocol(settings.connections),
        # asyncio's loop, not whichever is installed: uvicorn's "auto" takes uvloop when present
        # (the ray extra brings it), and under uvloop a connection past the cap is closed
        # without its 503 when descriptors run short; the connection bounds are tested on asyncio.
        loop="asyncio",
        backlog=ACCEPT_BACKLOG,
        timeout_keep_alive=math.ceil(settings.connections.keep_alive_timeout_s),
    )
    install_repeated_log_filter()  # after uvicorn.Config: it (re)configures its loggers
    server = DrainingServer(config)
    try:
        with sigterm_drains(server):
            server.run()
    except SystemExit:  # uvicorn exits 3 when the lifespan startup fails
        if app.error is None:
            raise
        raise app.error from None  # main() prints its message in one line and returns 2
    return 0


def cmd_score(args: argparse.Namespace, settings: Settings) -> int:
    import cv2

    from .app import build_engine
    from .overlay import encode_png, render_overlay

    engine = build_engine(settings)
    frames = []
    for path in args.frames:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise RewardServiceError(f"cannot read image {path}")
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    result = engine.rewards(
        frames,
        instructions=args.instruction,
        targets=args.target,
        **reward_option_values(args),
    )
    if result.synthetic:
        print(
            "WARNING: synthetic (untrained) weights: these rewards are meaningless", file=sys.stderr
        )
    print("frame\ttarget\treward\tmax_prob")
    for index, path in enumerate(args.frames):
        reward, target = float(result.rewards[index]), result.targets[index]
        print(f"{path}\t{target}\t{reward:.6f}\t{float(result.maps[index].max()):.4f}")
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            image = render_overlay(
                frames[index],
                result.maps[index],
                target=target,
                reward=reward,
                synthetic=result.synthetic,
                map_scale=args.scale,
            )
            (args.out / f"{path.stem}_overlay.png").write_bytes(encode_png(image))
    return 0


def cmd_inspect(args: argparse.Namespace, settings: Settings) -> int:
    from .app import build_engine
    from .tools.inspect_episodes import load_episode, score_episode, write_report

    episodes = [load_episode(path, args.max_frames) for path in args.episodes]  # fail early
    engine = build_engine(settings)
    if engine.info.synthetic:
        print("WARNING: synthetic (untrained) weights: the reports are noise", file=sys.stderr)
    for episode in episodes:
        report = score_episode(
            engine, episode, target=args.target, instruction=args.instruction,
            **reward_option_values(args),
        )  # fmt: skip
        for path in write_report(report, args.out, map_scale=args.scale):
            print(path)
    return 0


@functools.cache
def openapi_yaml() -> str:
    """The contract as YAML (built from the app once per process: it depends only on the code)."""
    import yaml

    from .app import create_app

    spec = create_app(Settings(checkpoint="synthetic:0")).openapi()
    return yaml.safe_dump(spec, sort_keys=False, allow_unicode=True, width=100)


def repository_openapi_path(start: Path) -> Path | None:
    """``openapi.yaml`` at the root of the reward-service checkout holding ``start``, if any:
    run elsewhere, the command must not drop (or compare) an ``openapi.yaml`` in whatever
    directory it happens to run in."""
    for directory in (start, *start.parents):
        project = directory / "pyproject.toml"
        if project.is_file() and re.search(
            r'^name = "reward-service"$', project.read_text("utf-8"), re.M
        ):
            return directory / "openapi.yaml"
    return None


def cmd_openapi(args: argparse.Namespace) -> int:
    output = args.output or repository_openapi_path(Path.cwd().resolve())
    if output is None:
        print(
            "error: not inside the reward-service repository: pass --output PATH",
            file=sys.stderr,
        )
        return 2
    text = openapi_yaml()
    if args.check:
        if not output.is_file():
            print(f"{output} not found: nothing to check", file=sys.stderr)
            return 1
        if output.read_text("utf-8") != text:
            print(f"{output} is out of date: run `reward-service openapi`", file=sys.stderr)
            return 1
        print(f"{output} is up to date")
        return 0
    output.write_text(text, "utf-8")
    print(f"wrote {output}")
    return 0


def weights_destination(args: argparse.Namespace, settings: Settings) -> Path | None:
    """Where ``weights fetch`` writes: --dest, else the configured checkpoint path, else the
    cache; ``None`` when the configuration uses synthetic weights (nothing to fetch)."""
    if args.dest is not None:
        return Path(args.dest).expanduser()
    if args.cache_dir is not None:
        return default_weights_path(Path(args.cache_dir).expanduser())
    if settings.checkpoint and settings.checkpoint.startswith("synthetic:"):
        return None
    if settings.checkpoint:
        return Path(settings.checkpoint).expanduser()
    return settings.weights_path()


def settings_table() -> str:
    """Markdown table of every setting: flag, environment variable, default, meaning."""
    rows = ["| flag | environment variable | default | meaning |", "| --- | --- | --- | --- |"]
    for flag, path, field in settings_flags():
        default = field.get_default(call_default_factory=True)
        shown = "" if default is None or default == [] else f"`{default}`"
        description = (field.description or "").replace("|", "\\|").replace("<", "&lt;")
        rows.append(f"| `{flag}` | `{env_name(path)}` | {shown} | {description} |")
    return "\n".join(rows) + "\n"


def settings_from_environment() -> Settings | None:
    """The weights commands' settings (environment only); None after printing why they are bad."""
    try:
        return Settings()
    except ValidationError as exc:
        print(f"invalid settings:\n{exc}", file=sys.stderr)
        return None


def cmd_weights_fetch(args: argparse.Namespace) -> int:
    from .weights.fetch import OFFICIAL_ATTN_MD5, fetch_weights

    settings = settings_from_environment()
    if settings is None:
        return 2
    destination = weights_destination(args, settings)
    if destination is None:
        print("checkpoint is synthetic:<seed>: no weights to fetch")
        return 0
    path = fetch_weights(
        destination.parent,
        urls=args.url or settings.weights_urls,
        md5=args.md5 or OFFICIAL_ATTN_MD5,
        filename=destination.name,
        progress=not args.no_progress,
    )
    print(path)
    return 0


def cmd_weights_import(args: argparse.Namespace) -> int:
    from .weights.importing import import_weights

    settings = settings_from_environment()
    if settings is None:
        return 2
    # A synthetic checkpoint in the configuration fetches nothing, but an explicit import still
    # means "put this file where serve looks for the official weights".
    destination = weights_destination(args, settings) or settings.weights_path()
    allow = args.allow_unknown_weights or settings.allow_unknown_weights
    path = import_weights(
        args.path, destination, allow_unknown_weights=allow, progress=not args.no_progress
    )
    print(path)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    refused = secret_flag_error(args)
    if refused is not None:
        print(f"error: {refused}", file=sys.stderr)
        return 2
    try:
        settings = (
            settings_from_args(args)
            if args.command in ("serve", "score", "inspect", "relabel")
            else None
        )
    except ValidationError as exc:
        print(f"invalid settings:\n{exc}", file=sys.stderr)
        return 2
    configure_logging(settings.log_level if settings else "info")
    try:
        if args.command == "serve":
            assert settings is not None
            return cmd_serve(settings)
        if args.command == "score":
            assert settings is not None
            return cmd_score(args, settings)
        if args.command == "inspect":
            assert settings is not None
            return cmd_inspect(args, settings)
        if args.command == "relabel":
            from .tools.relabel import run as cmd_relabel

            assert settings is not None
            return cmd_relabel(args, settings, reward_option_values(args))
        if args.command == "record-vizdoom":
            from .labelled.record import run as cmd_record_vizdoom

            return cmd_record_vizdoom(args)
        if args.command == "train-grounding":
            from .grounding.command import run as cmd_train_grounding

            return cmd_train_grounding(args)
        if args.command == "evaluate":
            from .evaluation.evaluate import run as cmd_evaluate

            return cmd_evaluate(args)
        if args.command == "openapi":
            return cmd_openapi(args)
        if args.command == "settings":
            print(settings_table(), end="")
            return 0
        if args.weights_command == "import":
            return cmd_weights_import(args)
        return cmd_weights_fetch(args)
    except RewardServiceError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
