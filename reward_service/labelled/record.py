"""Record labelled ViZDoom episodes headless: frames, the labels buffer and each object's name and
bounding box (the ground truth that :mod:`reward_service.evaluation` measures maps against).

The policy is scripted and random, seeded: it holds one of a few moves (turn left/right, forward,
back, strafe, forward while turning) for a few steps, weighted towards turning, so that objects
sweep across the view and grow and shrink as the player moves. It never shoots, and god mode keeps
it alive, so monsters stay on screen; a scenario that ends (a timeout, an item reached) starts
again inside the same file. One frame is kept every ``every`` game tics. Frames where no object of
the word table is visible are kept only up to ``max_empty_share`` of the frames, so that most
frames show a target and some show none (negatives for the AUROC).

Splits are by scenario (each has its own map), never by frame: :data:`SPLITS` puts every object
class of the held-out scenarios on other maps in train, which the manifest checks.

The same seed gives the same files: ViZDoom runs synchronously with its seed set from the
recording seed, the scenario and the episode number, and the policy draws from a numpy generator
seeded the same way.

Example::

    reward-service record-vizdoom data/vizdoom --episodes 2 --frames-per-episode 100 --seed 0
"""

from __future__ import annotations

import argparse
import json
import os
import zlib
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from .words import PLAYER_CLASS, WordTable, load_words, words_json

__all__ = ["SPLITS", "RecordJob", "record", "state_objects"]

SPLITS: dict[str, str] = {
    "basic": "train",
    "simpler_basic": "train",
    "defend_the_center": "train",
    "defend_the_line": "train",
    "health_gathering": "train",
    "deadly_corridor": "train",
    "deathmatch": "train",
    "rocket_basic": "held_out",
    "predict_position": "held_out",
    "health_gathering_supreme": "held_out",
    "take_cover": "held_out",
}
"""Scenario → split. Held-out objects (Cacodemon, the medkit, imps and their fireballs) also
appear in train on other maps (basic, health_gathering, defend_the_line); the held-out only
Poison vial is listed by the manifest's ``held_out_only_words`` (checked by word: the held-out
``CustomMedikit`` is the same "medkit" as train's ``Medikit``)."""

POLICY = "random-moves-v1"
"""The name recorded in each episode's meta: change it when the policy's draws change."""

MOVES: tuple[tuple[str, ...], ...] = (
    ("TURN_LEFT",),
    ("TURN_RIGHT",),
    ("MOVE_FORWARD",),
    ("MOVE_BACKWARD",),
    ("MOVE_LEFT",),
    ("MOVE_RIGHT",),
    ("MOVE_FORWARD", "TURN_LEFT"),
    ("MOVE_FORWARD", "TURN_RIGHT"),
    (),
)
MOVE_WEIGHTS = np.array([3, 3, 2, 1.5, 1, 1, 1.5, 1.5, 0.5])
BUTTONS = ("TURN_LEFT", "TURN_RIGHT", "MOVE_FORWARD", "MOVE_BACKWARD", "MOVE_LEFT", "MOVE_RIGHT")
HOLD_STEPS = (1, 7)  # a move is held for [1, 7) steps
MAX_STEPS_PER_FRAME = 20  # give up on an episode after this many steps per wanted frame


@dataclass(frozen=True)
class RecordJob:
    """What to record: ``episodes`` files of up to ``frames_per_episode`` frames per scenario."""

    out: Path
    scenarios: Sequence[str] = tuple(SPLITS)
    episodes: int = 2
    frames_per_episode: int = 150
    seed: int = 0
    every: int = 4
    max_empty_share: float = 0.2

    def __post_init__(self) -> None:
        unknown = [s for s in self.scenarios if s not in SPLITS]
        if unknown:
            raise InvalidInputError(
                f"unknown scenario {', '.join(unknown)} (known: {', '.join(SPLITS)})"
            )
        if min(self.episodes, self.frames_per_episode, self.every) < 1:
            raise InvalidInputError("--episodes, --frames-per-episode and --every must be >= 1")
        if not 0.0 <= self.max_empty_share <= 1.0:
            raise InvalidInputError("--max-empty-share must be in [0, 1]")


def episode_seed(seed: int, scenario: str, n: int) -> int:
    """The ViZDoom and policy seed of episode ``n`` of ``scenario`` (stable across runs)."""
    entropy = [seed, zlib.crc32(scenario.encode()), n]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def _game(scenario: str, seed: int, timeout_tics: int) -> Any:
    import vizdoom as vzd  # an extra: pip install 'reward-service[vizdoom]'

    game = vzd.DoomGame()
    game.load_config(os.path.join(vzd.scenarios_path, f"{scenario}.cfg"))
    game.set_window_visible(False)
    game.set_sound_enabled(False)
    game.set_screen_format(vzd.ScreenFormat.RGB24)
    game.set_screen_resolution(vzd.ScreenResolution.RES_320X240)
    game.set_labels_buffer_enabled(True)
    game.set_available_buttons([getattr(vzd.Button, b) for b in BUTTONS])
    game.set_episode_timeout(timeout_tics)
    game.set_mode(vzd.Mode.PLAYER)
    game.add_game_args("+sv_cheats 1")  # for god mode: the policy never dies
    game.set_seed(seed % 2**31)
    game.init()
    return game


def _new_episode(game: Any) -> None:
    game.new_episode()
    game.send_game_command("god")


def state_objects(state: Any) -> list[dict[str, Any]]:
    """A ViZDoom state's labelled objects as the episodes store them, the player excluded:
    ``[{"value", "name", "x", "y", "width", "height"}]``. With ``state.labels_buffer`` this is
    what :func:`~reward_service.labelled.episodes.object_mask` takes, on a live game too (the
    ground-truth focal reward of ``bench/learning.py``)."""
    return [
        {"value": int(o.value), "name": str(o.object_name), "x": int(o.x), "y": int(o.y),
         "width": int(o.width), "height": int(o.height)}
        for o in state.labels
        if o.object_name != PLAYER_CLASS
    ]  # fmt: skip


def _moves(rng: np.random.Generator) -> Iterator[list[int]]:
    """Button vectors, a move held for a few steps at a time."""
    weights = MOVE_WEIGHTS / MOVE_WEIGHTS.sum()
    while True:
        move = MOVES[rng.choice(len(MOVES), p=weights)]
        action = [int(b in move) for b in BUTTONS]
        for _ in range(int(rng.integers(*HOLD_STEPS))):
            yield action


def record_episode(
    job: RecordJob, scenario: str, n: int, words: WordTable, on_frame: Any = None
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """One episode's arrays (for ``np.savez_compressed``) and its meta."""
    seed = episode_seed(job.seed, scenario, n)
    wanted = job.frames_per_episode
    game = _game(scenario, seed, timeout_tics=wanted * job.every * MAX_STEPS_PER_FRAME + 100)
    frames: list[np.ndarray] = []  # each uint8 [240, 320, 3]
    labels: list[np.ndarray] = []  # each uint8 [240, 320]
    objects: list[list[dict[str, Any]]] = []
    empty = restarts = steps = 0
    try:
        _new_episode(game)
        moves = _moves(np.random.default_rng(seed))
        while len(frames) < wanted and steps < wanted * MAX_STEPS_PER_FRAME:
            if game.is_episode_finished():
                _new_episode(game)
                restarts += 1
            state = game.get_state()
            if state is not None:
                listed = state_objects(state)
                visible = any(words.word(str(o["name"])) for o in listed)
                if visible or empty < job.max_empty_share * (len(frames) + 1):
                    empty += not visible
                    frames.append(np.array(state.screen_buffer, dtype=np.uint8))
                    labels.append(np.array(state.labels_buffer, dtype=np.uint8))
                    objects.append(listed)
                    if on_frame is not None:
                        on_frame()
            game.make_action(next(moves), job.every)
            steps += 1
        doom_map = str(game.get_doom_map())
    finally:
        game.close()
    if not frames:
        raise InvalidInputError(f"{scenario}: no frames recorded in {steps} steps")
    meta = {
        "scenario": scenario,
        "map": doom_map,
        "seed": job.seed,
        "episode": n,
        "episode_seed": seed,
        "split": SPLITS[scenario],
        "policy": POLICY,
        "every_tics": job.every,
        "frames": len(frames),
        "frames_without_objects": empty,
        "restarts": restarts,
    }
    arrays = {
        "frames": np.stack(frames),  # uint8 [T, 240, 320, 3]
        "labels": np.stack(labels),  # uint8 [T, 240, 320]
        "objects": np.array(json.dumps(objects)),
        "meta": np.array(json.dumps(meta)),
    }
    return arrays, meta


def record(job: RecordJob, progress: bool = True) -> dict[str, Any]:
    """Record every scenario's episodes under ``job.out``; returns (and writes) the manifest."""
    from tqdm import tqdm

    words = load_words()
    job.out.mkdir(parents=True, exist_ok=True)
    (job.out / "words.json").write_text(words_json())
    total = len(job.scenarios) * job.episodes * job.frames_per_episode
    bar = tqdm(total=total, unit="frame", desc="record-vizdoom", disable=not progress)
    episodes, classes_by_scenario = [], {}
    try:
        for scenario in job.scenarios:
            classes: Counter[str] = Counter()
            for n in range(job.episodes):
                bar.set_postfix_str(f"{scenario} {n}")
                arrays, meta = record_episode(job, scenario, n, words, on_frame=bar.update)
                path = job.out / meta["split"] / f"{scenario}-{job.seed}-{n}.npz"
                path.parent.mkdir(exist_ok=True)
                partial = path.with_name(path.stem + ".partial.npz")  # readers never see half
                np.savez_compressed(partial, **arrays)  # type: ignore[arg-type]
                partial.replace(path)
                for listed in json.loads(str(arrays["objects"])):
                    classes.update({o["name"] for o in listed})
                episodes.append({"path": str(path.relative_to(job.out)), **meta})
            classes_by_scenario[scenario] = dict(sorted(classes.items()))
    finally:
        bar.close()
    manifest = _manifest(job, episodes, classes_by_scenario, words)
    (job.out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def _manifest(
    job: RecordJob,
    episodes: list[dict[str, Any]],
    classes_by_scenario: dict[str, dict[str, int]],
    words: WordTable,
) -> dict[str, Any]:
    splits: dict[str, dict[str, Any]] = {}
    for episode in episodes:
        split = splits.setdefault(
            episode["split"],
            {"scenarios": [], "episodes": 0, "frames": 0, "frames_without_objects": 0,
             "classes": Counter()},
        )  # fmt: skip
        if episode["scenario"] not in split["scenarios"]:
            split["scenarios"].append(episode["scenario"])
            split["classes"].update(classes_by_scenario[episode["scenario"]])
        split["episodes"] += 1
        split["frames"] += episode["frames"]
        split["frames_without_objects"] += episode["frames_without_objects"]
    for split in splits.values():
        split["classes"] = dict(sorted(split["classes"].items()))

    def split_words(name: str) -> set[str]:
        return {w for c in splits.get(name, {}).get("classes", {}) if (w := words.word(c))}

    return {
        "seed": job.seed,
        "policy": POLICY,
        "every_tics": job.every,
        "frames_per_episode": job.frames_per_episode,
        "episodes_per_scenario": job.episodes,
        "max_empty_share": job.max_empty_share,
        "note": "classes count the frames an object of that class is labelled in (any size); "
        "frames_without_objects have no object of the word table in view",
        "splits": splits,
        "held_out_only_words": sorted(split_words("held_out") - split_words("train")),
        "scenarios": {
            s: {"split": SPLITS[s], "classes": c} for s, c in classes_by_scenario.items()
        },
        "episodes": episodes,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``reward-service record-vizdoom``'s flags."""
    parser.add_argument("out", type=Path, help="folder: <out>/<split>/<scenario>-<seed>-<n>.npz")
    parser.add_argument(
        "--scenarios", nargs="+", default=list(SPLITS), choices=list(SPLITS), metavar="SCENARIO",
        help=f"ViZDoom scenarios (default: all; splits: {json.dumps(SPLITS)})",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, default=2, help="files per scenario")
    parser.add_argument("--frames-per-episode", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every", type=int, default=4, help="game tics between kept frames")
    parser.add_argument(
        "--max-empty-share", type=float, default=0.2,
        help="most of an episode's frames that show no object of the word table",
    )  # fmt: skip
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Record, then print where and how much (the manifest says the rest)."""
    job = RecordJob(
        out=args.out,
        scenarios=tuple(args.scenarios),
        episodes=args.episodes,
        frames_per_episode=args.frames_per_episode,
        seed=args.seed,
        every=args.every,
        max_empty_share=args.max_empty_share,
    )
    manifest = record(job, progress=not args.no_progress)
    for name, split in manifest["splits"].items():
        print(
            f"{name}: {split['episodes']} episodes, {split['frames']} frames "
            f"({split['frames_without_objects']} without objects) from "
            + ", ".join(split["scenarios"])
        )
    print(f"wrote {args.out / 'manifest.json'}")
    return 0
