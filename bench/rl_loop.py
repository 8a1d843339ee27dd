"""The number an RL user feels: env-steps/s of a real ViZDoom loop with the focal reward, against
the same loop without it.

    python -m bench.rl_loop                   # writes bench/results/rl_loop.json
    python -m bench.rl_loop --quick           # tiny models, 1 and 4 envs, short rounds

For each model (tiny and full MineCLIP, tiny and ViT-B-16 OpenCLIP at ViZDoom's 240×320; synthetic
weights, which do not change speed) a server runs on loopback TCP and another on a Unix socket.
For 1 env (:class:`~reward_client.gym.FocalRewardWrapper`) and 4 and 16 envs
(:class:`~reward_client.gym.VectorFocalRewardWrapper` over a ``SyncVectorEnv``) one shared env
(or vector env) is stepped with random actions by every configuration in alternating rounds
(``bench.run.interleaved``): the bare loop, the wrapper over TCP, over the Unix socket and, for
1 env, the wrapper over the engine in this process (torch's default intra-op threads, as the
server's model thread runs it), so that what HTTP adds to a step is the difference of two loops
timed in the same rounds, and the same client on httpx's transport (``transport=``) instead of
its own kept-alive connections (``reward_client/_transport.py``), so that what those save shows.
The share of step time spent waiting for the reward is the time in the client's ``rewards``
call over the round's wall time. Only ratios within one run mean anything: the VM's speed drifts.
"""

from __future__ import annotations

import argparse
import signal
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import httpx
import torch

from bench.machine import load_average, machine_facts
from bench.run import RESULTS, interleaved, stopped_after, write_results
from reward_client import RewardClient
from reward_client._wire import ModelSummary, RewardResult
from reward_service.app import build_engine
from reward_service.backends.openclip import TINY_ARCH
from reward_service.config import Settings
from reward_service.engine import RewardEngine
from reward_service.testing import ServerProcess

ENV_ID = "VizdoomBasic-v1"
FRAME_KEY = "screen"  # ViZDoom's 240×320 RGB frame in its Dict observation
TARGET = "monster"
SCREEN = "240x320"


@dataclass(frozen=True)
class Model:
    """A served model: the server's flags beyond ``--checkpoint synthetic:0``."""

    name: str
    preset: str  # MineCLIP's --model-preset (ignored by the OpenCLIP backend)
    args: tuple[str, ...] = ()

    def settings(self, cache: Path) -> Settings:
        """The same configuration in process (for the in-process baseline)."""
        values: dict[str, Any] = dict(zip(self.args[::2], self.args[1::2], strict=True))
        return Settings(
            checkpoint="synthetic:0",
            model_preset=self.preset,
            dtype="float32",
            cache_dir=cache,
            **{key.removeprefix("--").replace("-", "_"): value for key, value in values.items()},
        )


MODELS = (
    Model("mineclip-tiny", "tiny"),
    Model("openclip-tiny", "attn", ("--backend", f"openclip:{TINY_ARCH}", "--input-size", SCREEN)),
    Model("mineclip", "attn"),
    Model("openclip-vit-b-16", "attn", ("--backend", "openclip:ViT-B-16", "--input-size", SCREEN)),
)
TINY = ("mineclip-tiny", "openclip-tiny")
ONE_ENV_ONLY = frozenset({"in_process", "tcp_httpx", "uds_httpx"})
"""Configurations measured for 1 env only: the baselines of the per-request overhead (the
engine in process; the client on httpx's transport instead of its own connections)."""


class InProcessClient:
    """The engine behind the one client method the focal wrappers call per step (``rewards``),
    so that the in-process loop runs the very same wrapper code as the served ones."""

    def __init__(self, engine: RewardEngine) -> None:
        self.engine = engine

    def rewards(
        self,
        frames: Any,
        *,
        targets: list[str],
        retry: Any = None,
        return_maps: bool = True,
        **options: Any,
    ):
        result = self.engine.rewards(frames, targets=targets, **options)
        info = self.engine.info
        model = ModelSummary(info.name, info.fingerprint, info.weights, result.synthetic)
        maps = result.maps if return_maps else None  # a wire option: what the reply carries
        return RewardResult(result.rewards, maps, result.targets, None, model, {})

    def config(self) -> dict[str, Any]:
        return {"in_process": True}

    def close(self) -> None:
        pass


def focal_env(env: Any, client: Any, num_envs: int, grid: tuple[int, int]) -> Any:
    """The product's focal wrapper around ``env`` (the one place the bench builds one)."""
    from reward_client.gym import FocalRewardWrapper, VectorFocalRewardWrapper

    wrapper = FocalRewardWrapper if num_envs == 1 else VectorFocalRewardWrapper
    return wrapper(env, client, target=TARGET, frame_key=FRAME_KEY, grid=grid, close_client=False)


def make_env(num_envs: int) -> Any:
    import vizdoom.gymnasium_wrapper  # noqa: F401  (registers the Vizdoom*-v1 envs)

    if num_envs == 1:
        return gym.make(ENV_ID)
    return gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID) for _ in range(num_envs)])


class TimedClient:
    """A client whose ``rewards`` calls are timed (the loop's wait for the reward); the rest is
    the wrapped client's. Closing it leaves the client open (the bench closes its own)."""

    def __init__(self, client: Any) -> None:
        self.client, self.waited_s = client, 0.0

    def rewards(self, *args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        try:
            return self.client.rewards(*args, **kwargs)
        finally:
            self.waited_s += time.perf_counter() - started

    def config(self) -> dict[str, Any]:
        return self.client.config()

    def close(self) -> None:
        pass


class Loop:
    """``steps`` steps of random actions through ``stepper`` (the bare env or a wrapper around
    the shared env), resetting where an episode ended (through the same stepper)."""

    def __init__(self, stepper: Any, num_envs: int, seed: int, client: TimedClient | None) -> None:
        self.stepper, self.num_envs, self.client = stepper, num_envs, client
        self.space = stepper.action_space
        self.space.seed(seed)
        self.waits_s: list[float] = []  # per run: the time spent waiting for rewards

    def run(self, steps: int) -> None:
        waited = self.client.waited_s if self.client is not None else 0.0
        for _ in range(steps):
            _, _, terminated, truncated, _ = self.stepper.step(self.space.sample())
            if self.num_envs == 1 and (terminated or truncated):
                self.stepper.reset()  # vector envs reset themselves (NEXT_STEP autoreset)
        if self.client is not None:
            self.waits_s.append(self.client.waited_s - waited)


def measure(
    loops: dict[str, Loop], steps: int, seconds: float, min_rounds: int, num_envs: int
) -> dict[str, Any]:
    """Alternating rounds of ``steps`` steps per configuration; env-steps/s, ratios to the bare
    loop per round (median), the share of wall time spent waiting for rewards."""
    durations = interleaved(
        {name: (lambda lp=loop: lp.run(steps)) for name, loop in loops.items()},
        seconds,
        min_rounds=min_rounds,
    )
    out: dict[str, Any] = {"steps_per_round": steps, "rounds": len(durations["bare"])}
    for name, times in durations.items():
        waited_s = sum(loops[name].waits_s[-len(times) :])  # the timed rounds' (no warm-up)
        row = {
            "env_steps_per_s": num_envs * steps * len(times) / sum(times),
            "ms_per_step_median": statistics.median(times) / steps * 1000,
            "share_of_bare": statistics.median(
                b / t for b, t in zip(durations["bare"], times, strict=True)
            ),
        }
        if name != "bare":
            row["request_ms_per_step"] = waited_s / (steps * len(times)) * 1000
            row["waiting_share"] = waited_s / sum(times)
        out[name] = row
    if "in_process" in durations:
        for name in durations.keys() - {"bare", "in_process"}:
            out[name]["ms_over_in_process_median"] = statistics.median(
                (t - i) / steps * 1000
                for t, i in zip(durations[name], durations["in_process"], strict=True)
            )
    return out


def steps_for(loop: Loop, target_s: float) -> int:
    """Steps per round such that the slowest configuration's round takes about ``target_s``."""
    started = time.perf_counter()
    loop.run(2)
    per_step = (time.perf_counter() - started) / 2
    return max(1, round(target_s / per_step))


def run_model(model: Model, args: argparse.Namespace, cache: Path) -> dict[str, Any]:
    sock = Path(tempfile.mkdtemp(prefix="rl-loop-")) / "reward.sock"
    servers = {
        "tcp": ServerProcess(cache, preset=model.preset, args=model.args),
        "uds": ServerProcess(cache, preset=model.preset, args=model.args, uds=sock),
    }
    engine = build_engine(model.settings(cache))
    engine.warm_up()
    clients: dict[str, Any] = {}
    with stopped_after(clients, servers):
        for server in servers.values():
            server.start(timeout_s=900)
        clients["tcp"] = RewardClient(servers["tcp"].url, encoding="msgpack")
        clients["uds"] = RewardClient(servers["uds"].url, encoding="msgpack", uds=str(sock))
        clients["tcp_httpx"] = RewardClient(
            servers["tcp"].url, encoding="msgpack", transport=httpx.HTTPTransport()
        )
        clients["uds_httpx"] = RewardClient(
            servers["uds"].url, encoding="msgpack", transport=httpx.HTTPTransport(uds=str(sock))
        )
        grid = clients["tcp"].server_info().grid
        clients["in_process"] = InProcessClient(engine)
        out: dict[str, Any] = {"grid": list(grid)}
        for num_envs in args.envs:
            env = make_env(num_envs)
            env.reset(seed=0)
            loops = {"bare": Loop(env, num_envs, 0, None)}
            for name, client in clients.items():
                if name in ONE_ENV_ONLY and num_envs != 1:
                    continue  # the overhead question is the single env's
                timed = TimedClient(client)
                wrapped = focal_env(env, timed, num_envs, grid)
                wrapped.reset(seed=0)
                loops[name] = Loop(wrapped, num_envs, 0, timed)
            steps = steps_for(loops["tcp"], args.round_s)
            row = measure(loops, steps, args.seconds, args.min_rounds, num_envs)
            out[f"{num_envs}_envs"] = row
            env.close()
            print(f"{model.name} {num_envs} envs: {summary_line(row)}", flush=True)
        return out


def summary_line(row: dict[str, Any]) -> str:
    parts = [f"bare {row['bare']['env_steps_per_s']:.0f}/s"]
    for name in ("in_process", "tcp", "uds", "tcp_httpx", "uds_httpx"):
        if name in row:
            r = row[name]
            over = r.get("ms_over_in_process_median")
            parts.append(
                f"{name} {r['env_steps_per_s']:.1f}/s ({r['share_of_bare']:.1%} of bare, "
                f"waiting {r['waiting_share']:.0%}"
                + (f", +{over:.2f} ms/step over in-process" if over is not None else "")
                + ")"
            )
    return "; ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="*", default=None, help="names (default: all)")
    parser.add_argument("--envs", nargs="*", type=int, default=None, help="default 1 4 16")
    parser.add_argument("--seconds", type=float, default=None, help="per row (default 20)")
    parser.add_argument("--round-s", type=float, default=None, help="per configuration round")
    parser.add_argument("--min-rounds", type=int, default=None)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="the servers' cache (default: a new one)"
    )
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a timeout still stops the servers
    quick = args.quick
    args.models = args.models or list(TINY if quick else [m.name for m in MODELS])
    args.envs = args.envs or ([1, 4] if quick else [1, 4, 16])
    args.seconds = args.seconds or (3.0 if quick else 20.0)
    args.round_s = args.round_s or (0.3 if quick else 1.0)
    args.min_rounds = args.min_rounds or (3 if quick else 5)
    cache = args.cache_dir or Path(tempfile.mkdtemp(prefix="rl-loop-cache-"))
    report: dict[str, Any] = {
        "what": f"env-steps/s of a random-action {ENV_ID} loop through the focal wrappers "
        "against the bare loop, alternating rounds; synthetic weights, float32",
        "machine": machine_facts("cpu", torch.get_num_threads()),
        "env_id": ENV_ID,
        "load_before": load_average(),
        "models": {},
    }
    for model in MODELS:
        if model.name in args.models:
            report["models"][model.name] = run_model(model, args, cache)
    write_results(report, args.output, "rl_loop.json")


if __name__ == "__main__":
    main()
