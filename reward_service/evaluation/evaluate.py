"""``reward-service evaluate EPISODES --url URL``: do a served model's maps find the object?

For every labelled frame (:mod:`reward_service.labelled`) and every object word of the word table
that its episode shows, the command asks the service at ``--url`` for the map of that word, and
compares it with the ground truth laid over the same patch grid
(:func:`~reward_service.labelled.episodes.patch_fractions`). Frames of that episode where the
object is out of view stay in: they are the negatives of the AUROC. Per word and overall it
reports the :mod:`.metrics`, each beside three baselines on the same items:

* ``chance`` — a uniformly random map (seeded);
* ``prior`` — a fixed map, the same on every frame: how often each patch is on the object,
  from ``--prior-from`` (the train split: per word, pooled over its scenarios, since held-out
  scenarios are not in train) or else from the evaluated episodes themselves (per scenario and
  word: an optimistic prior). Its focal reward is constant, so its Spearman is undefined;
* ``synthetic`` — untrained weights of the same architecture at the same input size, served by a
  ``reward-service serve --checkpoint synthetic:0`` this command starts on 127.0.0.1 (or the
  one at ``--synthetic-url``). A random network already points at salient objects: this, not
  chance, is the bar a trained model must clear.

It writes ``report.json`` and ``report.png`` (:mod:`.figure`) into ``--output``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import tempfile
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InvalidInputError
from ..labelled.episodes import find_labelled, load_labelled, patch_fractions
from ..labelled.words import WordTable, load_words
from ..rewards.focal import focal_kernel
from .metrics import METRICS, scores

if TYPE_CHECKING:
    from .client import MapsClient

__all__ = ["Items", "evaluate", "prior_maps"]

ARMS = ("model", "synthetic", "prior", "chance")
CHANCE_SEED = 0
SYNTHETIC_READY_S = 600.0  # a cold start computes the vocabulary's prompt ensembles
FIGURE_EXAMPLES = 8


@dataclass
class Items:
    """The scored items: one frame asked about one word, in episode order."""

    words: list[str] = field(default_factory=list)
    scenarios: list[str] = field(default_factory=list)
    fractions: list[np.ndarray] = field(default_factory=list)  # each float32 [rows, cols]
    maps: dict[str, list[np.ndarray]] = field(default_factory=lambda: defaultdict(list))
    rewards: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    examples: list[dict[str, Any]] = field(default_factory=list)

    def select(self, word: str | None) -> np.ndarray:
        """Indices of a word's items (all for None)."""
        return np.array([i for i, w in enumerate(self.words) if word is None or w == word], int)


def episode_words(objects: list[list[dict[str, Any]]], table: WordTable) -> list[str]:
    """The table's words for the classes an episode shows, in table order."""
    shown = {o["name"] for listed in objects for o in listed}
    return [w for w in table.words if any(c in shown for c in table.classes_for(w))]


def prior_maps(
    paths: list[Path], table: WordTable, grid: tuple[int, int], by_scenario: bool
) -> dict[tuple[str, str], np.ndarray]:
    """How often each patch is on the object: float [rows, cols] per (scenario, word), or per
    ("", word) pooled over scenarios when ``by_scenario`` is False."""
    sums: dict[tuple[str, str], np.ndarray] = {}
    counts: dict[tuple[str, str], int] = defaultdict(int)
    for path in paths:
        episode = load_labelled(path)
        scenario = str(episode.meta.get("scenario", "")) if by_scenario else ""
        for word in episode_words(episode.objects, table):
            classes = table.classes_for(word)
            key = (scenario, word)
            for t in range(len(episode.frames)):
                on = patch_fractions(episode.mask(t, classes), grid) > 0
                sums[key] = sums.get(key, np.zeros(grid)) + on
                counts[key] += 1
    return {key: total / counts[key] for key, total in sums.items()}


@contextmanager
def synthetic_server(model: dict[str, Any], cache_dir: Path) -> Iterator[str]:
    """``reward-service serve --checkpoint synthetic:0`` of the model's backend, architecture
    and input size on 127.0.0.1; yields its URL."""
    from ..testing import ServerProcess

    backend, arch = model.get("backend", "mineclip"), str(model.get("architecture", ""))
    if backend == "openclip":
        height, width = model["input_size"]
        args: tuple[str, ...] = (
            "--backend",
            f"openclip:{arch}",
            "--input-size",
            f"{height}x{width}",
        )
        preset = "attn"
    else:
        args, preset = (), arch.removeprefix("mineclip-") or "attn"
    cache_dir.mkdir(parents=True, exist_ok=True)
    log = Path(tempfile.mkdtemp(prefix="evaluate-")) / "synthetic-server.log"
    server = ServerProcess(cache_dir, args=args, preset=preset, log_path=log)
    try:
        server.start(timeout_s=SYNTHETIC_READY_S)
    except (RuntimeError, TimeoutError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InvalidInputError(
            f"the synthetic baseline's server did not start ({first}); its log: {log}"
        ) from exc
    try:
        yield server.url
    finally:
        server.stop()


def collect(
    paths: list[Path],
    table: WordTable,
    clients: dict[str, MapsClient],
    words: list[str] | None,
    progress: bool,
) -> Items:
    """Ask every client for every (frame, word) item of the episodes."""
    from tqdm import tqdm

    grid = clients["model"].grid
    items = Items()
    seen_examples: set[tuple[str, str]] = set()
    bar = tqdm(total=len(paths), unit="episode", desc="evaluate", disable=not progress)
    try:
        for path in paths:
            episode = load_labelled(path)
            scenario = str(episode.meta.get("scenario", path.stem))
            for word in episode_words(episode.objects, table):
                if words is not None and word not in words:
                    continue
                classes = table.classes_for(word)
                masks = [episode.mask(t, classes) for t in range(len(episode.frames))]
                fractions = [patch_fractions(m, grid) for m in masks]
                for arm, client in clients.items():
                    maps, rewards = client.maps(episode.frames, [word] * len(episode.frames))
                    items.maps[arm] += list(maps)
                    items.rewards[arm] += rewards.tolist()
                start = len(items.words)
                items.words += [word] * len(masks)
                items.scenarios += [scenario] * len(masks)
                items.fractions += fractions
                visible = [t for t, f in enumerate(fractions) if f.max() > 0]
                if visible and (scenario, word) not in seen_examples:
                    seen_examples.add((scenario, word))
                    t = visible[len(visible) // 2]
                    items.examples.append(
                        {"scenario": scenario, "word": word, "index": start + t,
                         "frame": episode.frames[t], "mask": masks[t]}
                    )  # fmt: skip
                bar.set_postfix_str(f"{scenario} {word}")
            bar.update()
    finally:
        bar.close()
    if not items.words:
        chosen = f" among {', '.join(words)}" if words else ""
        raise InvalidInputError(f"no frames show an object of the word table{chosen}")
    return items


def baseline_maps(
    items: Items, priors: dict[tuple[str, str], np.ndarray], grid: tuple[int, int]
) -> None:
    """Add the chance and prior arms' maps (rewards None: computed from the maps)."""
    rng = np.random.default_rng(CHANCE_SEED)
    items.maps["chance"] = list(rng.random((len(items.words), *grid)).astype(np.float32))
    uniform = np.full(grid, 0.5)
    for scenario, word in zip(items.scenarios, items.words, strict=True):
        prior = priors.get((scenario, word), priors.get(("", word), uniform))
        items.maps["prior"].append(prior)


def _clean(value: Any) -> Any:
    """NaN → None, for JSON."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def score_all(items: Items, kernel: np.ndarray, positive_fraction: float) -> dict[str, Any]:
    """Metrics per word and overall for each arm present."""
    arms = [arm for arm in ARMS if items.maps.get(arm)]
    groups: dict[str, str | None] = {w: w for w in dict.fromkeys(items.words)}
    groups["overall"] = None
    fractions = np.stack(items.fractions)  # [N, rows, cols]
    out: dict[str, Any] = {}
    for name, word in groups.items():
        index = items.select(word)
        out[name] = {}
        for arm in arms:
            maps = np.stack(items.maps[arm])[index]
            rewards = np.asarray(items.rewards[arm])[index] if items.rewards.get(arm) else None
            out[name][arm] = _clean(
                scores(maps, fractions[index], rewards, kernel, positive_fraction)
            )
        out[name]["scenarios"] = sorted({items.scenarios[i] for i in index})
    return out


def evaluate(
    episodes: Path,
    url: str,
    *,
    output: Path,
    prior_from: Path | None = None,
    synthetic_url: str | None = None,
    synthetic: bool = True,
    cache_dir: Path | None = None,
    positive_fraction: float = 0.25,
    kernel: str = "gaussian",
    words: list[str] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Score the service at ``url`` on ``episodes``; write and return the report."""
    from ..config import DEFAULT_CACHE_DIR
    from .client import MapsClient  # httpx: only once there is work
    from .figure import write_figure

    if not 0.0 < positive_fraction <= 1.0:
        raise InvalidInputError("--positive-fraction must be in (0, 1]")
    paths = find_labelled(episodes)
    for path in paths:  # fail on a bad file before any request
        load_labelled(path)
    table = load_words(_words_file(episodes))
    for word in words or []:
        table.check_word(word)
    client = MapsClient(url, kernel=kernel)
    clients = {"model": client}
    grid = client.grid
    k = focal_kernel(kernel, grid)
    with contextlib.ExitStack() as stack:
        if synthetic:
            if synthetic_url is None:
                cache = (cache_dir or DEFAULT_CACHE_DIR).expanduser()
                synthetic_url = stack.enter_context(synthetic_server(client.model, cache))
            clients["synthetic"] = MapsClient(synthetic_url, kernel=kernel)
            stack.callback(clients["synthetic"].close)
            if clients["synthetic"].grid != grid:
                raise InvalidInputError(
                    f"the synthetic server's grid {clients['synthetic'].grid} is not {grid}"
                )
        stack.callback(client.close)
        items = collect(paths, table, clients, words, progress)
        prior_paths = find_labelled(prior_from) if prior_from is not None else paths
        priors = prior_maps(prior_paths, table, grid, by_scenario=prior_from is None)
        baseline_maps(items, priors, grid)
        synthetic_model = clients["synthetic"].model if "synthetic" in clients else None
    results = score_all(items, k, positive_fraction)
    manifest_path = episodes / "manifest.json"
    report = {
        "episodes": str(episodes),
        "frames": len(items.words),
        "url": url,
        "model": _model_summary(client.model),
        "synthetic_model": _model_summary(synthetic_model) if synthetic_model else None,
        "kernel": kernel,
        "positive_fraction": positive_fraction,
        "prior": {
            "source": str(prior_from) if prior_from else "the evaluated episodes",
            "keyed_by": "word (pooled over the source's scenarios)"
            if prior_from
            else "scenario and word (optimistic: fitted on the frames it is scored on)",
        },
        "chance": f"uniform random maps, seed {CHANCE_SEED}",
        "metrics": {
            "pointing": "argmax patch on the object (fraction > 0), over frames showing it",
            "auroc": f"patch probability vs patch >= {positive_fraction:g} object, all frames",
            "iou": "IoU of the patches above one threshold (best over thresholds, pooled)",
            "spearman": "rank correlation of the focal reward with the ground-truth map's "
            f"({kernel} kernel), over frames",
        },
        "held_out_only_words": json.loads(manifest_path.read_text()).get("held_out_only_words")
        if manifest_path.exists()
        else None,
        "words": {w: r for w, r in results.items() if w != "overall"},
        "overall": results["overall"],
    }
    output.mkdir(parents=True, exist_ok=True)
    (output / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    write_figure(output / "report.png", report, items)
    return report


def _model_summary(model: dict[str, Any]) -> dict[str, Any]:
    keys = ("name", "backend", "architecture", "synthetic", "weights", "fingerprint", "grid")
    return {k: model.get(k) for k in (*keys, "input_size")}


def _words_file(episodes: Path) -> Path | None:
    """The recording's own ``words.json`` (in the folder given or one above, as for a split
    folder), else None for the shipped table."""
    for folder in [episodes, *episodes.parents][:3]:
        if (folder / "words.json").is_file():
            return folder / "words.json"
    return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``reward-service evaluate``'s flags."""
    parser.add_argument(
        "episodes",
        type=Path,
        help="labelled episodes (record-vizdoom's folder, a split folder or one .npz)",
    )
    parser.add_argument("--url", required=True, help="the service to measure")
    parser.add_argument(
        "--output",
        type=Path,
        default=Path("evaluation"),
        help="folder for report.json and report.png",
    )
    parser.add_argument(
        "--prior-from",
        type=Path,
        default=None,
        metavar="TRAIN_DIR",
        help="fit the fixed-location prior on these episodes (the train split); "
        "default: on the evaluated episodes",
    )
    parser.add_argument(
        "--synthetic-url",
        default=None,
        help="a running synthetic:0 server of the same architecture to use as "
        "the synthetic baseline, instead of starting one",
    )
    parser.add_argument("--no-synthetic-baseline", action="store_true")
    parser.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help="the synthetic server's cache (default: the service's own default)",
    )
    parser.add_argument(
        "--positive-fraction",
        type=float,
        default=0.25,
        help="a patch counts as object for AUROC and IoU when at least this "
        "fraction of it is object",
    )
    parser.add_argument("--kernel", default="gaussian", help="the focal kernel (as the service's)")
    parser.add_argument("--words", nargs="+", default=None, help="only these object words")
    parser.add_argument("--no-progress", action="store_true")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Evaluate, then print each word's and the overall line of each arm."""
    logging.getLogger("httpx").setLevel(logging.WARNING)  # not a line per request
    report = evaluate(
        args.episodes,
        args.url,
        output=args.output,
        prior_from=args.prior_from,
        synthetic_url=args.synthetic_url,
        synthetic=not args.no_synthetic_baseline,
        cache_dir=args.cache_dir,
        positive_fraction=args.positive_fraction,
        kernel=args.kernel,
        words=args.words,
        progress=not args.no_progress,
    )
    print(f"{report['model']['name']} on {report['frames']} frames of {args.episodes}")
    for name, result in [*report["words"].items(), ("overall", report["overall"])]:
        for arm in ARMS:
            if arm in result:
                values = "  ".join(f"{m} {_fmt(result[arm][m])}" for m in METRICS)
                print(f"  {name:<14} {arm:<9} {values}")
    print(f"wrote {args.output / 'report.json'} and {args.output / 'report.png'}")
    return 0


def _fmt(value: float | None) -> str:
    return "  -  " if value is None else f"{value:.3f}"
