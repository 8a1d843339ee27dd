"""``reward-service relabel``: focal rewards (and maps) for recorded episodes, as a batch job.

An episode is what ``reward-service inspect`` reads (the same reader): a directory of frame images
(PNG/JPEG, in natural file-name order), an ``.npz``/``.npy`` holding a uint8 [T, H, W, 3] array
(``frames``, else its only array) or a video file (read with OpenCV).
A directory holding no images is a collection: its episodes are its children.

Each episode's output — ``<name>.rewards.npz`` or ``<name>.rewards.parquet``, beside the input or
in ``--output`` — is written to a temporary file and renamed into place, so it exists only when
complete: a rerun skips finished episodes and recomputes the one an interruption cut short.

In-process by default (one engine, frames scored in batches); with ``--ray`` the episodes go
through Ray Data, ``map_batches`` over a pool of actors that each hold an engine, and every actor
writes its episodes' outputs itself (a shared filesystem on a multi-node cluster). Both paths call
:func:`score_episode`, so they give the same rewards.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InvalidInputError

if TYPE_CHECKING:
    from ..config import Settings
    from ..engine import RewardEngine

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mkv", ".mov", ".webm", ".gif"})
MAX_EPISODE_FRAMES = 1 << 20  # an episode is read whole (its rewards are written whole)
FORMATS = ("npz", "parquet")


@dataclass(frozen=True)
class RelabelJob:
    """What to compute for every episode (plain values: it travels to Ray actors)."""

    instruction: str | None = None
    target: str | None = None
    options: dict[str, Any] = field(default_factory=dict)  # RewardOptions fields
    maps: bool = False
    fmt: str = "npz"
    output: Path | None = None
    batch_frames: int = 32

    def __post_init__(self) -> None:
        if (self.instruction is None) == (self.target is None):
            raise InvalidInputError("give exactly one of instruction, target")
        if self.fmt not in FORMATS:
            raise InvalidInputError(f"format must be one of {FORMATS}, got {self.fmt!r}")

    def output_for(self, episode: Path) -> Path:
        name = episode.stem if episode.is_file() else episode.name
        folder = self.output if self.output is not None else episode.parent
        return folder / f"{name}.rewards.{self.fmt}"


@dataclass
class RelabelSummary:
    """Which episodes a run computed and which it found finished."""

    scored: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)
    frames: int = 0


def find_episodes(paths: Sequence[Path]) -> list[Path]:
    """The episodes named by ``paths`` (collections expanded), sorted, each once."""
    found: list[Path] = []
    for path in paths:
        if not path.exists():
            raise InvalidInputError(f"{path} does not exist")
        if is_episode(path):
            found.append(path)
        elif path.is_dir():
            found += [child for child in sorted(path.iterdir()) if is_episode(child)]
        else:
            raise InvalidInputError(f"{path} is not an episode (frames dir, .npz or video)")
    return sorted(set(found))


def is_episode(path: Path) -> bool:
    from .inspect_episodes import ARRAY_SUFFIXES, IMAGE_SUFFIXES

    if path.is_dir():
        return any(child.suffix.lower() in IMAGE_SUFFIXES for child in path.iterdir())
    if path.name.endswith(".rewards.npz"):  # an output of ours
        return False
    return path.suffix.lower() in ARRAY_SUFFIXES | VIDEO_SUFFIXES


def read_episode(path: Path) -> np.ndarray:
    """An episode's frames: uint8 RGB [T, H, W, 3] (the inspector's reader, every frame)."""
    from .inspect_episodes import load_episode  # imports the engine: only once there is work

    return np.stack(load_episode(path, max_frames=MAX_EPISODE_FRAMES).frames)


def score_episode(engine: RewardEngine, frames: np.ndarray, job: RelabelJob) -> dict[str, Any]:
    """Rewards [T] (and maps [T, rows, cols]) of one episode, ``job.batch_frames`` at a time."""
    rewards, maps, targets = [], [], []
    for start in range(0, len(frames), job.batch_frames):
        result = engine.rewards(
            frames[start : start + job.batch_frames],
            instructions=job.instruction,
            targets=job.target,
            **job.options,
        )
        rewards.append(result.rewards)
        maps.append(result.maps)
        targets += list(result.targets)
    info = engine.info
    return {
        "rewards": np.concatenate(rewards).astype(np.float32),  # [T]
        "maps": np.concatenate(maps).astype(np.float32) if job.maps else None,  # [T, rows, cols]
        "targets": targets,
        "fingerprint": info.fingerprint,
        "synthetic": info.synthetic,
    }


def write_atomically(path: Path, write: Callable[[Any], None]) -> None:
    """``write(file)`` into a temporary file beside ``path``, then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            write(file)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_output(path: Path, scored: dict[str, Any]) -> None:
    if path.suffix == ".npz":
        arrays = {
            "rewards": scored["rewards"],
            "targets": np.asarray(scored["targets"]),
            "fingerprint": np.asarray(scored["fingerprint"]),
            "synthetic": np.asarray(scored["synthetic"]),
        }
        if scored["maps"] is not None:
            arrays["maps"] = scored["maps"]
        write_atomically(path, lambda file: np.savez(file, **arrays))
        return
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns: dict[str, Any] = {
        "frame": np.arange(len(scored["rewards"]), dtype=np.int64),
        "reward": scored["rewards"],
        "target": scored["targets"],
    }
    if scored["maps"] is not None:
        columns["map"] = list(scored["maps"].reshape(len(scored["maps"]), -1))
    metadata = {"fingerprint": scored["fingerprint"], "synthetic": str(scored["synthetic"])}
    table = pa.table(columns).replace_schema_metadata(metadata)
    write_atomically(path, lambda file: pq.write_table(table, file))


def relabel_one(engine: RewardEngine, episode: Path, job: RelabelJob) -> int:
    """Score one episode and write its output; the number of frames."""
    frames = read_episode(episode)
    write_output(job.output_for(episode), score_episode(engine, frames, job))
    return len(frames)


def relabel(
    episodes: Sequence[Path],
    job: RelabelJob,
    *,
    engine: RewardEngine,
    progress: bool = False,
    on_scored: Callable[[Path], None] | None = None,
) -> RelabelSummary:
    """In-process: every unfinished episode with one engine."""
    summary, todo = _plan(episodes, job)
    for episode in _progress(todo, progress, len(summary.skipped)):
        summary.frames += relabel_one(engine, episode, job)
        summary.scored.append(episode)
        if on_scored is not None:
            on_scored(episode)
    return summary


class EpisodeScorer:
    """A Ray Data actor: one engine, scoring the episodes of each batch it is given."""

    def __init__(self, settings: dict[str, Any], job: RelabelJob) -> None:
        from ..app import build_engine
        from ..config import Settings

        self.engine = build_engine(Settings(**settings))
        self.job = job

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        counts = [relabel_one(self.engine, Path(str(p)), self.job) for p in batch["episode"]]
        return {"episode": batch["episode"], "frames": np.asarray(counts, dtype=np.int64)}


def relabel_with_ray(
    episodes: Sequence[Path],
    job: RelabelJob,
    *,
    settings: Settings,
    actors: int = 2,
    cpus_per_actor: float = 1.0,
    gpus_per_actor: float = 0.0,
    progress: bool = False,
) -> RelabelSummary:
    """Ray Data: the unfinished episodes, one per row, over ``actors`` engine-holding actors."""
    import ray

    summary, todo = _plan(episodes, job)
    if not todo:
        return summary
    if not ray.is_initialized():
        ray.init()
    dataset = ray.data.from_items([{"episode": str(path)} for path in todo])
    scored = dataset.map_batches(
        EpisodeScorer,
        fn_constructor_kwargs={"settings": settings.model_dump(), "job": job},
        batch_size=1,  # one episode per call: each finished one is written at once
        concurrency=actors,
        num_cpus=cpus_per_actor,
        num_gpus=gpus_per_actor,
    )
    for row in _progress(scored.iter_rows(), progress, len(summary.skipped), len(todo)):
        summary.scored.append(Path(row["episode"]))
        summary.frames += int(row["frames"])
    summary.scored.sort()
    return summary


def _plan(episodes: Sequence[Path], job: RelabelJob) -> tuple[RelabelSummary, list[Path]]:
    outputs: dict[Path, Path] = {}
    for episode in episodes:
        output = job.output_for(episode)
        if output in outputs:
            raise InvalidInputError(f"{episode} and {outputs[output]} would both write {output}")
        outputs[output] = episode
    summary = RelabelSummary(skipped=[e for e in episodes if job.output_for(e).is_file()])
    return summary, [e for e in episodes if not job.output_for(e).is_file()]


def _progress(items: Any, on: bool, done: int, total: int | None = None) -> Iterator[Any]:
    if not on:
        yield from items
        return
    from tqdm import tqdm

    count = total if total is not None else len(items)
    yield from tqdm(items, total=count, initial=0, desc=f"relabel ({done} already done)")


# --- command line (registered as `reward-service relabel` in cli.py) ----------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's own flags (cli.py adds the scoring options and the engine settings)."""
    parser.add_argument("episodes", nargs="+", type=Path, help="episodes or folders of them")
    task = parser.add_mutually_exclusive_group(required=True)
    task.add_argument("--instruction", help='e.g. "hunt a cow"')
    task.add_argument("--target", help='e.g. "cow"')
    parser.add_argument("--maps", action="store_true", help="also write the confidence maps")
    parser.add_argument("--format", choices=FORMATS, default="npz", dest="fmt")
    parser.add_argument("--output", type=Path, default=None, help="folder (default: beside)")
    parser.add_argument("--ray", action="store_true", help="Ray Data over an actor pool")
    parser.add_argument("--actors", type=int, default=2, help="engine actors (with --ray)")
    parser.add_argument("--cpus-per-actor", type=float, default=1.0)
    parser.add_argument("--gpus-per-actor", type=float, default=0.0)
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace, settings: Settings, options: dict[str, Any]) -> int:
    """``reward-service relabel``; ``options`` are the scoring options (RewardOptions fields)."""
    job = RelabelJob(
        instruction=args.instruction,
        target=args.target,
        options=options,
        maps=args.maps,
        fmt=args.fmt,
        output=args.output,
        batch_frames=settings.batching.max_batch_frames,
    )
    episodes = find_episodes(args.episodes)
    progress = not args.no_progress
    if (settings.checkpoint or "").startswith("synthetic:"):
        print(
            "WARNING: synthetic (untrained) weights: these rewards are meaningless", file=sys.stderr
        )
    if args.ray:
        summary = relabel_with_ray(
            episodes,
            job,
            settings=settings,
            actors=args.actors,
            cpus_per_actor=args.cpus_per_actor,
            gpus_per_actor=args.gpus_per_actor,
            progress=progress,
        )
    else:
        from ..app import build_engine

        summary = relabel(episodes, job, engine=build_engine(settings), progress=progress)
    print(
        f"scored {len(summary.scored)} episodes ({summary.frames} frames), "
        f"skipped {len(summary.skipped)} already done"
    )
    return 0
