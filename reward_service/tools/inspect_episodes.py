"""``reward-service inspect EPISODE...``: the inspector page's report, offline, as files.

For each episode (a directory of PNG/JPEG frames, a video or GIF, an ``.npz``/``.npy`` of uint8
[T, H, W, 3] frames, or one image) it writes

* ``<name>.gif`` — every frame with its confidence map overlaid (colour bar, reward, synthetic
  banner: :func:`reward_service.overlay.render_overlay`) above the episode's reward curves with
  the frame marked;
* ``<name>.html`` — one self-contained file (the animation and curves inline, no external
  asset) with the per-frame table, to attach to an issue or a lab notebook;
* ``<name>.csv`` — per frame: focal reward, MineCLIP video reward, max probability.

``<name>`` joins the input's parent directory, its stem and a hash of its absolute path, so two
episodes called ``run/ep.mp4`` and ``other/ep.mp4`` never overwrite each other's report.

Example::

    reward-service inspect runs/cow_hunt/ --instruction "hunt a cow" --out reports/
"""

from __future__ import annotations

import base64
import csv
import hashlib
import html
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from ..engine import RewardEngine
from ..errors import InvalidInputError
from ..overlay import MapScale, render_overlay
from .frame_arrays import read_frames_array

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg"})
ARRAY_SUFFIXES = frozenset({".npz", ".npy"})
VIDEO_WINDOW = 16  # COPL's MineCLIP reward window
SCORE_BATCH = 16
CURVE_ROWS = 96
FRAME_MS = 250


@dataclass(frozen=True)
class Episode:
    """Frames of one input, in order, with a display name per frame."""

    source: Path
    frames: list[np.ndarray]  # uint8 RGB [H, W, 3] each
    names: list[str]


@dataclass(frozen=True)
class EpisodeReport:
    """Per-frame outputs of one episode (float32 arrays of length T)."""

    episode: Episode
    targets: list[str]
    focal: np.ndarray
    mineclip: np.ndarray
    maps: np.ndarray  # [T, H, W]
    synthetic: bool


def _natural_key(path: Path) -> list[object]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def _read_image(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InvalidInputError(f"cannot read image {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _read_video(path: Path, max_frames: int) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames: list[np.ndarray] = []
    try:
        while len(frames) < max_frames:
            ok, bgr = capture.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    finally:
        capture.release()
    if not frames:
        raise InvalidInputError(f"cannot read any frame of {path} (not a video or GIF?)")
    return frames


def load_episode(path: Path, max_frames: int = 1024) -> Episode:
    """The frames of ``path`` (see the module docstring for what it may be), at most
    ``max_frames`` of them."""
    if path.is_dir():
        files = sorted(
            (p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key
        )[:max_frames]
        if not files:
            raise InvalidInputError(f"{path} holds no PNG or JPEG frames")
        return Episode(path, [_read_image(p) for p in files], [p.name for p in files])
    if not path.is_file():
        raise InvalidInputError(f"no such episode: {path}")
    suffix = path.suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return Episode(path, [_read_image(path)], [path.name])
    if suffix in ARRAY_SUFFIXES:
        array = read_frames_array(path, max_frames)  # checked from its header first
        return Episode(path, list(array), [f"{path.name}[{i}]" for i in range(len(array))])
    frames = _read_video(path, max_frames)
    return Episode(path, frames, [f"{path.name}#{i}" for i in range(len(frames))])


def report_name(path: Path) -> str:
    """``<parent>_<stem>-<hash>``: unique per absolute input path, readable at a glance."""
    resolved = path.resolve()
    digest = hashlib.sha1(str(resolved).encode()).hexdigest()[:8]
    parent = resolved.parent.name or "root"
    return re.sub(r"[^A-Za-z0-9._-]+", "_", f"{parent}_{resolved.stem}") + f"-{digest}"


def score_episode(
    engine: RewardEngine,
    episode: Episode,
    *,
    target: str | None = None,
    instruction: str | None = None,
    progress: bool = True,
    **options: Any,
) -> EpisodeReport:
    """Focal rewards and maps of every frame, and the MineCLIP video reward of the 16-frame
    window ending at each (left-padded with the black-frame embedding, as COPL does)."""
    count = len(episode.frames)
    focal, maps, embeddings, targets = [], [], [], []
    bar = tqdm(
        total=count, desc=f"scoring {episode.source.name}", unit="frame", disable=not progress
    )
    with bar:
        for start in range(0, count, SCORE_BATCH):
            chunk = episode.frames[start : start + SCORE_BATCH]
            result = engine.rewards(
                chunk, targets=target, instructions=instruction, return_embeddings=True,
                **options,
            )  # fmt: skip
            focal.append(result.rewards)
            maps.append(result.maps)
            assert result.embeddings is not None
            embeddings.append(result.embeddings)
            targets.extend(result.targets)
            bar.update(len(chunk))
    cls = np.concatenate(embeddings)  # [T, E]
    padded = np.concatenate([np.repeat(engine.pad_embedding()[None], VIDEO_WINDOW - 1, 0), cls])
    windows = np.stack([padded[i : i + VIDEO_WINDOW] for i in range(count)])  # [T, 16, E]
    prompt = instruction if instruction is not None else targets[0]
    mineclip = np.concatenate(
        [
            engine.mineclip_rewards(windows[start : start + SCORE_BATCH], prompt)
            for start in range(0, count, SCORE_BATCH)
        ]
    )
    return EpisodeReport(
        episode, targets, np.concatenate(focal), mineclip, np.concatenate(maps),
        engine.info.synthetic,
    )  # fmt: skip


def draw_curves(width: int, focal: np.ndarray, mineclip: np.ndarray, current: int) -> np.ndarray:
    """uint8 RGB [CURVE_ROWS, width, 3]: both reward curves, each over its own range (named on
    the left), the current frame marked."""
    panel = np.full((CURVE_ROWS, width, 3), 255, np.uint8)
    count = len(focal)
    left, right, top, bottom = 60, width - 8, 8, CURVE_ROWS - 8

    def x(i: int) -> int:
        return round(left + (0.5 if count == 1 else i / (count - 1)) * (right - left))

    for values, colour, label_row in ((focal, (40, 90, 200), 18), (mineclip, (220, 90, 0), 38)):
        low, high = float(values.min()), float(values.max())
        span = high - low if high - low > 1e-12 else 1.0
        points = [
            (x(i), round(bottom - (float(v) - low) / span * (bottom - top)))
            for i, v in enumerate(values)
        ]
        cv2.polylines(panel, [np.array(points, np.int32)], False, colour, 1, cv2.LINE_AA)
        name = "focal" if values is focal else "mineclip"
        cv2.putText(panel, name, (4, label_row), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1)
        cv2.putText(
            panel, f"{high:.3g}", (4, label_row + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.3, colour, 1
        )
    cv2.line(panel, (x(current), 0), (x(current), CURVE_ROWS - 1), (230, 0, 0), 1)
    return panel


def render_frames(
    report: EpisodeReport, *, map_scale: MapScale = "absolute", progress: bool = True
) -> list[np.ndarray]:
    """Each frame's overlay stacked above the curves, uint8 RGB."""
    out = []
    frames = report.episode.frames
    for index in tqdm(range(len(frames)), desc="drawing", unit="frame", disable=not progress):
        overlay = render_overlay(
            frames[index], report.maps[index], target=report.targets[index],
            reward=float(report.focal[index]), synthetic=report.synthetic, map_scale=map_scale,
        )  # fmt: skip
        curves = draw_curves(overlay.shape[1], report.focal, report.mineclip, index)
        out.append(np.vstack([overlay, curves]))
    return out


def encode_gif(images: Sequence[np.ndarray], frame_ms: int = FRAME_MS) -> bytes:
    animation = cv2.Animation()
    animation.frames = [cv2.cvtColor(image, cv2.COLOR_RGB2BGR) for image in images]
    animation.durations = [frame_ms] * len(images)
    animation.loop_count = 0
    ok, data = cv2.imencodeanimation(".gif", animation)
    if not ok:
        raise RuntimeError("GIF encoding failed")
    return bytes(data)


FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")
"""What makes a spreadsheet read a CSV cell as a formula (OWASP's list)."""


def csv_text(value: str) -> str:
    """A text cell that a spreadsheet shows as text: one starting like a formula (a frame or
    target name such as ``=HYPERLINK(...)``) gets a leading ``'``. Numbers are written as they
    are (a negative reward stays a number)."""
    return f"'{value}" if value.startswith(FORMULA_PREFIXES) else value


def rewards_csv(report: EpisodeReport) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["frame", "name", "target", "focal_reward", "mineclip_reward", "max_prob"])
    for index, name in enumerate(report.episode.names):
        writer.writerow(
            [index, csv_text(name), csv_text(report.targets[index]), f"{report.focal[index]:.6f}",
             f"{report.mineclip[index]:.6f}", f"{report.maps[index].max():.6f}"]
        )  # fmt: skip
    return buffer.getvalue()


def report_html(report: EpisodeReport, gif: bytes, title: str) -> str:
    """One HTML file that needs nothing else: the GIF inline as a data URI, a plain table."""
    warning = (
        '<p style="background:#c00;color:#fff;padding:.6em;font-weight:bold">SYNTHETIC '
        "WEIGHTS: the model is untrained; these maps and rewards are noise, not a real reward.</p>"
        if report.synthetic
        else ""
    )
    rows = "\n".join(
        f"<tr><td>{i}</td><td>{html.escape(name)}</td><td>{html.escape(report.targets[i])}</td>"
        f"<td>{report.focal[i]:.6f}</td><td>{report.mineclip[i]:.6f}</td>"
        f"<td>{report.maps[i].max():.4f}</td></tr>"
        for i, name in enumerate(report.episode.names)
    )
    image = base64.b64encode(gif).decode("ascii")
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font:14px system-ui,sans-serif;margin:1em}}td,th{{padding:2px 8px;text-align:right}}
td:nth-child(2),td:nth-child(3){{text-align:left}}</style></head>
<body><h1>{html.escape(title)}</h1>{warning}
<p>{len(report.episode.names)} frames of {html.escape(str(report.episode.source))}; focal reward
(blue) and MineCLIP video reward (orange) under each frame.</p>
<img alt="overlay animation" src="data:image/gif;base64,{image}">
<table><thead><tr><th>frame</th><th>name</th><th>target</th><th>focal</th><th>mineclip</th>
<th>max p</th></tr></thead><tbody>
{rows}
</tbody></table></body></html>
"""


def write_report(
    report: EpisodeReport, out_dir: Path, *, map_scale: MapScale = "absolute", progress: bool = True
) -> list[Path]:
    """Write ``<name>.gif``, ``.html`` and ``.csv`` into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    name = report_name(report.episode.source)
    gif = encode_gif(render_frames(report, map_scale=map_scale, progress=progress))
    paths = [out_dir / f"{name}.gif", out_dir / f"{name}.html", out_dir / f"{name}.csv"]
    paths[0].write_bytes(gif)
    paths[1].write_text(report_html(report, gif, name), "utf-8")
    paths[2].write_text(rewards_csv(report), "utf-8")
    return paths
