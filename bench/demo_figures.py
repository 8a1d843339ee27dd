"""The demo model's pictures in the docs, rendered from the shipped model on shipped ViZDoom
frames: ``python -m bench.demo_figures`` (rerun it after retraining ``demo:vizdoom``).

* ``docs/vizdoom-medkit.png`` (the quickstart's picture): the quickstart's frame with the
  ``medkit`` map of ``demo:vizdoom`` beside the same arch's synthetic weights (``synthetic:0``
  at the same input size), each as ``/v1/visualize`` draws it (absolute scale: a pale map is a
  low probability), the ground-truth medkits outlined in green.
* ``docs/inspector.png`` (the inspector page's screenshot): the page served by ``demo:vizdoom``
  on the shipped episode (``tests/data/frames/vizdoom``), scored for ``medkit`` in a headless
  Chromium (Playwright driving Debian's ``chromium``; ``CHROMIUM`` names another), a patch on
  the medkit hovered so that its top competing words show.

Both come from real servers on 127.0.0.1 (``reward_service.testing.ServerProcess``), nothing
from the network. ``--out DIR`` writes them elsewhere (the test does).
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np

REPO = Path(__file__).resolve().parent.parent
EPISODE = REPO / "tests/data/frames/vizdoom/health_gathering_supreme.npz"
"""The labelled episode (frames, labels, objects: record-vizdoom's format) the PNGs come from."""
FRAMES_DIR = REPO / "tests/data/frames/vizdoom/health_gathering_supreme"
QUICKSTART_FRAME = FRAMES_DIR / "003.png"
TARGET = "medkit"
ARCH = "reward-service-tiny-vit"
DEMO = "demo:vizdoom"
QUICKSTART_FIGURE = "vizdoom-medkit.png"
SCREENSHOT = "inspector.png"
OUTLINE_BGR = (0, 255, 0)


def serve(checkpoint: str, cache_dir: Path, input_size: str | None = None) -> Any:
    """``reward-service serve --backend openclip:<ARCH> --checkpoint ...`` (started)."""
    from reward_service.testing import ServerProcess

    cache_dir.mkdir(parents=True, exist_ok=True)
    args = ("--backend", f"openclip:{ARCH}", "--checkpoint", checkpoint)
    if input_size is not None:
        args += ("--input-size", input_size)
    return ServerProcess(cache_dir, args=args, preset="attn").start(timeout_s=600)


def frame_mask(index: int) -> np.ndarray:
    """bool [H, W]: the medkit pixels of the episode's frame ``index`` (the word table's classes
    for ``medkit``)."""
    from reward_service.labelled.episodes import load_labelled
    from reward_service.labelled.words import load_words

    episode = load_labelled(EPISODE)
    return episode.mask(index, load_words(None).classes_for(TARGET))


def visualize(url: str, frame: Path) -> np.ndarray:
    """``/v1/visualize``'s picture of ``frame`` for :data:`TARGET`, BGR."""
    import base64

    body = {"frame": {"png": base64.b64encode(frame.read_bytes()).decode()}, "target": TARGET}
    response = httpx.post(url + "/v1/visualize", json=body, timeout=120)
    response.raise_for_status()
    image = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return image


def outlined(picture: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The ground truth's outline drawn on the frame part of a ``/v1/visualize`` picture (the
    frame is its top-left, at the picture's width; what lies below it is the colour bar and
    caption)."""
    height, width = mask.shape
    scale = picture.shape[1] / width
    resized = cv2.resize(mask.astype(np.uint8), (picture.shape[1], round(height * scale)))
    contours, _ = cv2.findContours(resized, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = picture.copy()
    cv2.drawContours(out, contours, -1, OUTLINE_BGR, 2)
    return out


def quickstart_figure(demo_url: str, synthetic_url: str, out: Path) -> Path:
    index = int(QUICKSTART_FRAME.stem)
    mask = frame_mask(index)
    urls = (demo_url, synthetic_url)
    pictures = [outlined(visualize(url, QUICKSTART_FRAME), mask) for url in urls]
    gap = np.full((pictures[0].shape[0], 8, 3), 255, np.uint8)
    path = out / QUICKSTART_FIGURE
    cv2.imwrite(str(path), np.concatenate([pictures[0], gap, pictures[1]], axis=1))
    return path


def inspector_screenshot(url: str, out: Path) -> Path:
    """Score the shipped episode on the inspector page and screenshot the whole page."""
    from playwright.sync_api import sync_playwright

    chromium = os.environ.get("CHROMIUM", "/usr/bin/chromium")
    frames = sorted(FRAMES_DIR.glob("*.png"))
    index = int(QUICKSTART_FRAME.stem)
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=chromium, args=["--no-sandbox", "--disable-gpu"]
        )
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto(url + "/")
        page.wait_for_selector("body[data-ready='true']")
        if page.is_visible("#synthetic-banner"):
            raise RuntimeError(f"{url} serves synthetic weights, not the demo model")
        page.fill("#target", TARGET)
        page.set_input_files("#frames-input", [str(p) for p in frames])
        page.wait_for_function("() => !document.getElementById('score-button').disabled")
        page.click("#score-button")
        page.wait_for_selector("body[data-scored='true']", timeout=120_000)
        page.wait_for_function(
            f"() => document.querySelectorAll('#focal-curve circle.point').length === "
            f"{len(frames)}",
            timeout=120_000,
        )
        if "error" in (page.get_attribute("#status", "class") or ""):
            raise RuntimeError(f"the page says: {page.inner_text('#status')}")
        page.eval_on_selector(
            "#scrubber",
            "(s, i) => { s.value = String(i); s.dispatchEvent(new Event('input')); }",
            index,
        )
        # hover the patch at the centre of the frame's medkit pixels
        ys, xs = np.nonzero(frame_mask(index))
        box = page.locator("#view").bounding_box()
        assert box is not None and len(xs) > 0
        height, width = frame_mask(index).shape
        page.mouse.move(
            box["x"] + box["width"] * (xs.mean() + 0.5) / width,
            box["y"] + box["height"] * (ys.mean() + 0.5) / height,
        )
        page.wait_for_selector("#patch-tooltip:not([hidden])")
        path = out / SCREENSHOT
        path.write_bytes(page.screenshot(full_page=True))
        browser.close()
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs", help="folder to write to")
    parser.add_argument("--cache-dir", type=Path, default=None, help="text cache (default: temp)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    cache_dir = args.cache_dir or Path(tempfile.mkdtemp(prefix="demo-figures-"))
    demo = serve(DEMO, cache_dir / "demo")
    try:
        model = httpx.get(demo.url + "/v1/model", timeout=30).json()
        height, width = model["input_size"]
        synthetic = serve("synthetic:0", cache_dir / "synthetic", f"{height}x{width}")
        try:
            print(quickstart_figure(demo.url, synthetic.url, args.out))
        finally:
            synthetic.stop()
        print(inspector_screenshot(demo.url, args.out))
    finally:
        demo.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
