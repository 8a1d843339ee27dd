"""Where a single-frame ``/v1/rewards`` call's time goes: the same request (one 240×320 ViZDoom-size
frame, msgpack, on the client's own kept-alive connection over loopback TCP) to servers that do
less and less of the work, in alternating rounds, for each tiny model of the RL-loop bench.

    python -m bench.http_floor            # writes bench/results/http_floor.json
    python -m bench.http_floor --quick    # short rounds

Each configuration but the last runs in its own process:

* ``asyncio``: a bare ``asyncio.Protocol`` that reads the request head and body and writes a
  canned answer: the floor of Python's event loop, the kernel's loopback and the client;
* ``uvicorn``: ``serve``'s uvicorn setup (its bounded h11 protocol, asyncio's loop) around an
  ASGI app that reads the body and sends the canned answer: what the HTTP server adds;
* ``uvicorn-uvloop``: the same on uvloop, what swapping the loop would buy (``serve`` stays on
  asyncio's loop; ``reward_service/cli.py`` says why);
* ``service``: ``serve`` with the model (synthetic weights, float32), the request the client
  sends (the frame downsized to the model's input first, as the client does: tiny MineCLIP's is
  160×256); the replies' ``timings_ms`` say how long its model took, which splits its time into
  the model and the rest;
* ``service-client``: the same server through ``RewardClient.rewards`` on the 240×320 frame
  (what a focal wrapper calls: the downsize, the request built from the array, the reply parsed
  into arrays);
* ``in_process``: ``RewardEngine.rewards`` on the frame in this process (no HTTP at all).

The canned answer is the service's own reply to the frame, so every server sends as many bytes;
each server reports how many body bytes it read (``x-body-bytes``), checked on every call.
"""

from __future__ import annotations

import argparse
import asyncio
import re
import resource
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch

from bench.machine import load_average, machine_facts
from bench.omp_wait import MODELS, TARGET
from bench.run import RESULTS, interleaved, stopped_after, write_results
from reward_client import RewardClient
from reward_client._resize import downsize_frames
from reward_client._transport import KeepAliveConnections
from reward_client._wire import encode_rewards_request
from reward_service.testing import ServerProcess, free_port

FLOORS = ("asyncio", "uvicorn", "uvicorn-uvloop")
"""The servers that answer with the canned reply, cheapest first."""
TINY_MODELS = ("openclip-tiny", "mineclip-tiny")
"""The models measured (``bench.omp_wait.MODELS`` names them, with their ``serve`` flags)."""
FRAME_SHAPE = (1, 240, 320, 3)  # ViZDoom's screen, as bench.rl_loop's env renders it
CONTENT_LENGTH = re.compile(rb"\r\ncontent-length:[ \t]*(\d+)", re.IGNORECASE)


def canned_head(reply: bytes, body_bytes: int) -> bytes:
    """The head of a canned answer to a request whose body had ``body_bytes`` bytes."""
    return (
        b"HTTP/1.1 200 OK\r\ncontent-type: application/msgpack\r\n"
        b"content-length: %d\r\nx-body-bytes: %d\r\n\r\n" % (len(reply), body_bytes)
    )


class CannedAnswer(asyncio.Protocol):
    """Reads requests (head, then ``Content-Length`` body bytes), answers each with ``reply``."""

    def __init__(self, reply: bytes) -> None:
        self.reply = reply
        self.buffer = bytearray()
        self.body_left: int | None = None  # body bytes still to come; None: reading a head
        self.body_bytes = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        self.buffer += data
        while True:
            if self.body_left is None:
                end = self.buffer.find(b"\r\n\r\n")
                if end < 0:
                    return
                found = CONTENT_LENGTH.search(self.buffer, 0, end + 2)
                self.body_left = self.body_bytes = int(found.group(1)) if found else 0
                del self.buffer[: end + 4]
            if len(self.buffer) < self.body_left:
                return
            del self.buffer[: self.body_left]
            self.body_left = None
            self.transport.write(canned_head(self.reply, self.body_bytes) + self.reply)


def canned_app(reply: bytes) -> Any:
    """An ASGI app that reads each request's body and answers ``reply``."""

    async def app(scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return
        size = 0
        while True:
            message = await receive()
            size += len(message.get("body", b""))
            if not message.get("more_body", False):
                break
        headers = [(b"content-type", b"application/msgpack"), (b"x-body-bytes", b"%d" % size)]
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        await send({"type": "http.response.body", "body": reply})

    return app


def serve_floor(kind: str, port: int, reply: bytes) -> None:
    """Run one floor server (:data:`FLOORS`) on 127.0.0.1:``port`` until killed."""
    if kind == "asyncio":

        async def run() -> None:
            loop = asyncio.get_running_loop()
            server = await loop.create_server(lambda: CannedAnswer(reply), "127.0.0.1", port)
            await server.serve_forever()

        asyncio.run(run())
        return
    import uvicorn

    from reward_service.config import ConnectionSettings
    from reward_service.server.connections import bounded_protocol

    uvicorn.run(
        canned_app(reply),
        host="127.0.0.1",
        port=port,
        http=bounded_protocol(ConnectionSettings()),
        loop="uvloop" if kind == "uvicorn-uvloop" else "asyncio",
        log_level="warning",
        lifespan="off",
    )


def start_floor(
    kind: str, reply_path: Path, timeout_s: float = 60.0
) -> tuple[subprocess.Popen, str]:
    """A floor server in a subprocess of this module, once it accepts connections → (the
    process, its base URL)."""
    port = free_port()
    command = [
        sys.executable,
        "-m",
        "bench.http_floor",
        "--serve",
        kind,
        str(port),
        str(reply_path),
    ]
    process = subprocess.Popen(command, cwd=Path(__file__).resolve().parents[1])
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the {kind} floor server exited with {process.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return process, f"http://127.0.0.1:{port}"
        except OSError:
            time.sleep(0.05)
    process.kill()
    raise RuntimeError(f"the {kind} floor server did not listen within {timeout_s:g} s")


def post(connections: KeepAliveConnections, url: str, body: bytes, headers: dict) -> Any:
    """One ``POST /v1/rewards`` on a kept-alive connection; the server must have read the body."""
    reply = connections.request("POST", url, "/v1/rewards", body, headers)
    if reply.status_code != 200:
        raise RuntimeError(f"{url} answered {reply.status_code}: {reply.content[:200]!r}")
    read = reply.headers.get("x-body-bytes")
    if read is not None and int(read) != len(body):
        raise RuntimeError(f"{url} read {read} of the body's {len(body)} bytes")
    return reply


def run_model(name: str, args: argparse.Namespace) -> dict[str, Any]:
    preset, flags, _ = MODELS[name]
    cache = Path(tempfile.mkdtemp(prefix="http-floor-"))
    frame = np.random.default_rng(0).integers(0, 256, FRAME_SHAPE, dtype=np.uint8)
    service = ServerProcess(cache, preset=preset, args=flags)
    clients: dict[str, RewardClient] = {}
    floors: dict[str, subprocess.Popen] = {}
    connections = KeepAliveConnections(httpx.Timeout(60.0))
    with stopped_after(clients, {"service": service}):
        try:
            service.start(timeout_s=900)
            clients["service-client"] = RewardClient(service.url, encoding="msgpack")
            input_size = clients["service-client"].server_info().input_size
            sent = downsize_frames(frame, input_size)  # what the client sends
            body, headers = encode_rewards_request(sent, {"targets": [TARGET]}, {}, "msgpack")
            reply = post(connections, service.url, body, headers).content
            reply_path = cache / "reply.msgpack"
            reply_path.write_bytes(reply)
            urls = {"service": service.url}
            for kind in FLOORS:
                floors[kind], urls[kind] = start_floor(kind, reply_path)
            engine = in_process_engine(service, cache / "in-process")
            model_ms: list[float] = []  # per round: the service's model time per call
            faults: dict[str, list[float]] = {}  # per round: this process's page faults per call

            def rounds_of(name: str, call: Any, model: bool = False) -> Any:
                def run_round() -> None:
                    before, models = minor_faults(), []
                    for _ in range(args.calls):
                        answer = call()
                        if model:
                            models.append(service_model_ms(answer.content))
                    faults.setdefault(name, []).append((minor_faults() - before) / args.calls)
                    if model:
                        model_ms.append(statistics.fmean(models))

                return run_round

            def to(url: str) -> Any:
                return lambda: post(connections, url, body, headers)

            configurations = {kind: rounds_of(kind, to(urls[kind])) for kind in FLOORS}
            configurations["service"] = rounds_of("service", to(service.url), model=True)
            configurations["service-client"] = rounds_of(
                "service-client", lambda: clients["service-client"].rewards(frame, targets=[TARGET])
            )
            configurations["in_process"] = rounds_of(
                "in_process", lambda: engine.rewards(frame, targets=[TARGET])
            )
            durations = interleaved(configurations, args.seconds, min_rounds=args.min_rounds)
        finally:
            connections.close()
            for process in floors.values():
                process.kill()
                process.wait()
    per_call = {name: [t / args.calls * 1000 for t in times] for name, times in durations.items()}
    model = model_ms[1:]  # the first call of each is interleaved's untimed warm-up
    return {
        "calls_per_round": args.calls,
        "rounds": len(per_call["service"]),
        "sent_frame": list(sent.shape[1:3]),
        "body_bytes": len(body),
        "reply_bytes": len(reply),
        "rows": {
            row: {
                "ms_per_call_median": statistics.median(ms),
                "client_minor_faults_per_call_median": statistics.median(faults[row][1:]),
            }
            for row, ms in per_call.items()
        },
        "service_model_ms_median": statistics.median(model),
        "split_ms": split(per_call, model),
    }


def split(per_call: dict[str, list[float]], model: list[float]) -> dict[str, float]:
    """``service-client``'s time per layer: medians of the per-round differences (the rounds
    alternate, so a difference within a round is not moved by the VM's drift)."""

    def median_of(values: Any) -> float:
        return statistics.median(list(values))

    ms = per_call  # short: the zips below read as the rows they subtract
    return {
        "event_loop_kernel_client": median_of(ms["asyncio"]),
        "uvicorn_h11": median_of(u - a for u, a in zip(ms["uvicorn"], ms["asyncio"], strict=True)),
        "service_layers": median_of(
            s - u - m for s, u, m in zip(ms["service"], ms["uvicorn"], model, strict=True)
        ),
        "model_in_server": median_of(model),
        "client_arrays": median_of(
            c - s for c, s in zip(ms["service-client"], ms["service"], strict=True)
        ),
        "over_in_process": median_of(
            c - i for c, i in zip(ms["service-client"], ms["in_process"], strict=True)
        ),
        "model_in_server_over_in_process": median_of(
            m - i for m, i in zip(model, ms["in_process"], strict=True)
        ),
    }


def minor_faults() -> int:
    """This process's minor page faults so far (all threads)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def in_process_engine(service: ServerProcess, cache: Path) -> Any:
    """The served model, built in this process from the very flags ``service`` was started with
    (its dtype included: ``auto`` could pick another one here), with its own cache."""
    from reward_service.app import build_engine
    from reward_service.cli import build_parser, settings_from_args

    command = service.command()
    flags = command[command.index("reward_service.cli") + 1 :]
    settings = settings_from_args(build_parser().parse_args(flags))
    engine = build_engine(settings.model_copy(update={"cache_dir": cache}))
    engine.warm_up()
    return engine


def service_model_ms(content: bytes) -> float:
    """The model's share of a service reply (``timings_ms.model``: encode and score)."""
    import msgpack

    return float(msgpack.unpackb(content, raw=False)["timings_ms"]["model"])


def summary_line(name: str, result: dict[str, Any]) -> str:
    rows = result["rows"]
    cells = [f"{row} {value['ms_per_call_median']:.2f} ms" for row, value in rows.items()]
    parts = [f"{layer} {ms:+.2f}" for layer, ms in result["split_ms"].items()]
    return f"{name}: " + "; ".join(cells) + "\n  split (ms): " + ", ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--serve", nargs=3, metavar=("KIND", "PORT", "REPLY"), help=argparse.SUPPRESS
    )
    parser.add_argument("--models", nargs="*", choices=TINY_MODELS, default=list(TINY_MODELS))
    parser.add_argument("--seconds", type=float, default=None, help="per model (default 60)")
    parser.add_argument("--calls", type=int, default=None, help="per configuration round")
    parser.add_argument("--min-rounds", type=int, default=None)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.serve:
        kind, port, reply = args.serve
        serve_floor(kind, int(port), Path(reply).read_bytes())
        return
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a timeout still stops the servers
    args.seconds = args.seconds or (5.0 if args.quick else 60.0)
    args.calls = args.calls or (10 if args.quick else 40)
    args.min_rounds = args.min_rounds or (3 if args.quick else 10)
    report: dict[str, Any] = {
        "what": "one 240x320 frame per POST /v1/rewards (msgpack, loopback TCP, the client's "
        "own kept-alive connection) to servers doing less and less of the work, alternating "
        "rounds; synthetic weights, float32",
        "machine": machine_facts("cpu", torch.get_num_threads()),
        "load_before": load_average(),
        "models": {},
    }
    for name in args.models:
        report["models"][name] = run_model(name, args)
        print(summary_line(name, report["models"][name]), flush=True)
    write_results(report, args.output, "http_floor.json")


if __name__ == "__main__":
    main()
