"""``reward-service train-grounding EPISODES --output FILE``: train, save, measure, record.

Trains :mod:`.train` on the recording's train split, saves an open_clip state dict (float16),
reloads it the way ``serve --checkpoint FILE`` does, measures it and the same arch's synthetic
weights on the held-out split in process (:mod:`.quality`), and writes the provenance beside the
checkpoint (``FILE`` with ``.json``): the command, seed, config, data manifest, git commit,
training time and those metrics. ``reward-service evaluate`` against a real server is the
reference measurement; its report can be added to the provenance with ``--evaluate-report``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from .config import TrainConfig

__all__ = ["add_arguments", "provenance_path", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = TrainConfig(episodes="")
    parser.add_argument("episodes", type=Path, help="a recording (reward-service record-vizdoom)")
    parser.add_argument("--output", type=Path, required=True, help="checkpoint file to write")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument(
        "--arch", default=defaults.arch, help="open_clip arch (default: %(default)s)"
    )
    parser.add_argument(
        "--input-size", default="x".join(map(str, defaults.input_size)), help="HxW served"
    )
    parser.add_argument("--steps", type=int, default=defaults.steps, help="optimizer steps")
    parser.add_argument(
        "--minutes", type=float, default=defaults.minutes, help="wall-time cap (stops early)"
    )
    parser.add_argument("--batch", type=int, default=defaults.batch, help="frames per step")
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument(
        "--color-jitter", type=float, default=defaults.color_jitter,
        help="random brightness ± this share, per channel ± half of it (held-out maps have "
        "other lighting and textures); 0 turns it off",
    )  # fmt: skip
    parser.add_argument("--max-frames-per-episode", type=int, default=None)
    parser.add_argument("--threads", type=int, default=defaults.threads, help="torch threads")
    parser.add_argument("--train-split", default=defaults.split)
    parser.add_argument("--held-out-split", default="held_out", help="'' to skip measuring")
    parser.add_argument(
        "--evaluate-report", type=Path, default=None,
        help="a `reward-service evaluate` report.json of this checkpoint, copied into the "
        "provenance (then nothing is trained: the checkpoint must exist)",
    )  # fmt: skip
    parser.add_argument("--no-progress", action="store_true")


def provenance_path(checkpoint: Path) -> Path:
    """Where a checkpoint's provenance lives: beside it, ``.json`` for its suffix."""
    return checkpoint.with_suffix(".json")


def run(args: argparse.Namespace, argv: list[str] | None = None) -> int:
    from ..backends.openclip import parse_input_size
    from ..labelled.words import load_words
    from .train import provenance, save_checkpoint, train

    record_path = provenance_path(args.output)
    if args.evaluate_report is not None:
        record = json.loads(record_path.read_text())
        record["evaluate"] = json.loads(args.evaluate_report.read_text())
        record_path.write_text(json.dumps(record, indent=2) + "\n")
        print(f"added {args.evaluate_report} to {record_path}")
        return 0
    config = TrainConfig(
        episodes=str(args.episodes), seed=args.seed, arch=args.arch,
        input_size=parse_input_size(args.input_size), steps=args.steps, minutes=args.minutes,
        batch=args.batch, lr=args.lr, color_jitter=args.color_jitter,
        max_frames_per_episode=args.max_frames_per_episode,
        threads=args.threads, split=args.train_split,
    )  # fmt: skip
    table = load_words(_words_file(args.episodes))
    result = train(config, table, progress=not args.no_progress)
    save_checkpoint(result.model, args.output)
    record = provenance(config, result, sys.argv[2:] if argv is None else argv)
    if args.held_out_split:
        record["held_out_in_process"] = held_out_quality(
            config, args.output, table, result.words, args.held_out_split
        )
    record_path.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.output} and {record_path} ({result.steps_done} steps)")
    return 0


def held_out_quality(
    config: TrainConfig,
    checkpoint: Path,
    table: Any,
    words: tuple[str, ...],
    split: str = "held_out",
) -> dict[str, Any]:
    """Pointing/AUROC on the held-out split of the saved file and of ``synthetic:<seed>``."""
    from ..backends.openclip import OpenCLIPBackend, load_openclip
    from .data import episode_files, load_patch_targets
    from .quality import map_quality

    out: dict[str, Any] = {}
    files = episode_files(Path(config.episodes), split)
    for name, spec in (("trained", str(checkpoint)), ("synthetic", f"synthetic:{config.seed}")):
        backend = OpenCLIPBackend(
            load_openclip(config.arch, spec), "cpu", "float32", config.input_size
        )
        data = load_patch_targets(files, table, backend.grid, words=words)
        quality = map_quality(backend, data)
        print(f"held out, {name}: {quality.summary()}", file=sys.stderr)
        out[name] = quality.by_word
    return out


def _words_file(root: Path) -> Path | None:
    """The recording's own ``words.json`` (its words as recorded), else the shipped table."""
    path = Path(root) / "words.json"
    return path if path.is_file() else None
