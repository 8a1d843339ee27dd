"""The inspector page (``GET /``) and Swagger UI (``/docs``) in a real headless Chromium.

A real ``reward-service serve`` (tiny synthetic model) serves the page; Playwright drives Debian's
``chromium`` (it cannot download its own browser here). The page uploads real episode frames,
scores them over the public API, and the test reads what a person would see: the curve's points,
the colour bar, the overlay's pixels as the scrubber moves, the top competing words of a hovered
patch, the synthetic banner, the exported CSV (checked against the API's own answer) and the
exported overlay GIF (one frame per episode frame, each the viewer's overlay of that frame). The
docs' screenshot of the page (``docs/inspector.png``, the demo model on ViZDoom frames) is
rendered by ``bench/demo_figures.py``, which ``test_demo_figures.py`` runs.

Without Chromium or Playwright the module is skipped, except in CI (``CI`` set), where it fails.
"""

from __future__ import annotations

import base64
import csv
import io
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

import cv2
import httpx
import numpy as np
import pytest

from reward_service.options import MAX_TOP_WORDS
from tests.paths import REPO
from tests.servers import ServerProcess
from tests.test_frame_arrays import zip_bomb

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
FRAMES = sorted((REPO / "tests/data/frames/cow_hunt").glob("1*.png"))[:6]
API_KEY = "inspector-test-key"
MAX_FRAMES_PER_REQUEST = 4
READY_TIMEOUT_S = 600.0  # the warm-up of a cold text cache, on a loaded CI machine
TOP_WORDS = 3  # asked for on the page (its default is 5): the tooltip must follow the option
LABEL_PX = 28  # the caption band under each exported GIF frame (export.js)


def _browser_missing() -> str | None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (test extra)"
    if not (os.path.exists(CHROMIUM) or shutil.which(CHROMIUM)):
        return f"no Chromium at {CHROMIUM} (Debian package chromium)"
    return None


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    reason = _browser_missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the browser tests, but {reason}")
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(
            executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"]
        )
        yield launched
        launched.close()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One text-feature cache for this module's servers: the second skips the warm-up."""
    return tmp_path_factory.mktemp("inspector-cache")


@pytest.fixture(scope="module")
def server(cache_dir: Path) -> Iterator[ServerProcess]:
    # fewer frames per request than the episode has: the page must split its calls
    args = ("--limits-max-frames-per-request", str(MAX_FRAMES_PER_REQUEST))
    running = ServerProcess(cache_dir, args=args).start(timeout_s=READY_TIMEOUT_S)
    try:
        yield running
    finally:
        running.stop()


def offline_page(browser, external: list[str]):  # type: ignore[no-untyped-def]
    """A page that may reach only 127.0.0.1: anything else is recorded and refused.

    The pages' CSP forbids eval: ``wait_for_function`` gets functions (``"() => ..."``), not
    bare expressions, which Playwright would evaluate as strings while polling."""
    page = browser.new_page(viewport={"width": 1280, "height": 900}, accept_downloads=True)

    def guard(route) -> None:  # type: ignore[no-untyped-def]
        host = urlparse(route.request.url).hostname
        if host in ("127.0.0.1", "localhost"):
            route.continue_()
        else:
            external.append(route.request.url)
            route.abort()

    page.route("**/*", guard)
    # A Content-Security-Policy violation (the pages allow only their own origin) is recorded
    # with the external requests: every test that checks those checks these too.
    page.on(
        "console",
        lambda message: (
            external.append(f"CSP: {message.text}")
            if "Content Security Policy" in message.text
            else None
        ),
    )
    return page


def canvas_pixels(page, selector: str) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The canvas's pixels as uint8 RGB, read back through a PNG data URL."""
    url = page.eval_on_selector(selector, "c => c.toDataURL('image/png')")
    data = np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8)
    return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def scrub_to(page, index: int) -> None:  # type: ignore[no-untyped-def]
    page.eval_on_selector(
        "#scrubber",
        "(s, i) => { s.value = String(i); s.dispatchEvent(new Event('input')); }",
        index,
    )


def api_rewards(server: ServerProcess, target: str, paths: list[Path] | None = None) -> list[float]:
    frames = [{"png": base64.b64encode(p.read_bytes()).decode()} for p in paths or FRAMES]
    rewards: list[float] = []
    for start in range(0, len(frames), MAX_FRAMES_PER_REQUEST):
        response = httpx.post(
            server.url + "/v1/rewards",
            json={
                "frames": frames[start : start + MAX_FRAMES_PER_REQUEST],
                "target": target,
                "options": {"return_maps": False},
            },
            timeout=60,
        )
        response.raise_for_status()
        rewards += [result["reward"] for result in response.json()["results"]]
    return rewards


def api_top_words(server: ServerProcess, path: Path, target: str) -> dict:
    response = httpx.post(
        server.url + "/v1/rewards",
        json={
            "frames": [{"png": base64.b64encode(path.read_bytes()).decode()}],
            "target": target,
            "options": {"top_words": TOP_WORDS},
        },
        timeout=60,
    )
    response.raise_for_status()
    return response.json()["results"][0]


def check_tooltip(page, server: ServerProcess, frame: int, row: int, col: int) -> None:  # type: ignore[no-untyped-def]
    """The hovered patch's tooltip lists the API's top words there, with their probabilities."""
    page.wait_for_selector("#patch-tooltip:not([hidden])")
    assert page.get_attribute("#patch-tooltip", "data-frame") == str(frame)
    assert f"patch ({row}, {col})" in page.inner_text("#patch-tooltip .title")
    items = page.eval_on_selector_all(
        "#patch-tooltip li", "items => items.map(i => [i.dataset.word, Number(i.dataset.prob)])"
    )
    assert len(items) == TOP_WORDS
    probs = [p for _, p in items]
    assert probs == sorted(probs, reverse=True) and 0 < sum(probs) <= 1 + 1e-6
    expected = api_top_words(server, FRAMES[frame], "cow")["top_words"]
    words = [expected["words"][i] for i in expected["indices"][row][col]]
    assert [w for w, _ in items] == words
    assert probs == pytest.approx(expected["probs"][row][col], abs=1e-6)
    # what a person reads: one line per word, its probability beside it
    shown = [
        re.fullmatch(r"(.+?)\s*(\d\.\d{4})", text.strip())
        for text in page.locator("#patch-tooltip li").all_inner_texts()
    ]
    assert all(shown), shown
    assert [m.group(1) for m in shown if m] == words
    assert [float(m.group(2)) for m in shown if m] == pytest.approx(probs, abs=1e-4)
    box = page.locator("#patch-tooltip").bounding_box()
    assert box is not None and box["height"] < 40 + 20 * TOP_WORDS  # no word wrapped


def api_maps(server: ServerProcess, target: str) -> list[dict]:
    frames = [{"png": base64.b64encode(p.read_bytes()).decode()} for p in FRAMES]
    results: list[dict] = []
    for start in range(0, len(frames), MAX_FRAMES_PER_REQUEST):
        body = {"frames": frames[start : start + MAX_FRAMES_PER_REQUEST], "target": target}
        response = httpx.post(server.url + "/v1/rewards", json=body, timeout=60)
        response.raise_for_status()
        results += response.json()["results"]
    return results


def check_tooltip_leaves_the_patch_visible(page) -> None:  # type: ignore[no-untyped-def]
    """Hovering patch after patch (every column of the middle row, right to left, then the
    corners), the tooltip never overlaps the patch under the pointer and stays inside the
    viewer. Frame 3's middle patches list words too long for either side of the patch."""
    scrub_to(page, 2)
    box = page.locator("#view").bounding_box()
    assert box is not None
    rows, cols = 10, 16
    cell_x, cell_y = box["width"] / cols, box["height"] / rows
    patches = [(5, c) for c in reversed(range(cols))] + [(0, 0), (0, 15), (9, 0), (9, 15)]
    for row, col in patches:
        x, y = box["x"] + (col + 0.5) * cell_x, box["y"] + (row + 0.5) * cell_y
        page.mouse.move(x, y)
        page.wait_for_function(
            "t => document.querySelector('#patch-tooltip .title').textContent.includes(t)",
            arg=f"patch ({row}, {col})",
        )
        tip = page.locator("#patch-tooltip").bounding_box()
        assert tip is not None
        left, top = box["x"] + col * cell_x, box["y"] + row * cell_y
        apart = (
            tip["x"] >= left + cell_x
            or tip["x"] + tip["width"] <= left
            or tip["y"] >= top + cell_y
            or tip["y"] + tip["height"] <= top
        )
        assert apart, (row, col, tip, (left, top, cell_x, cell_y))
        inside = (
            tip["x"] >= box["x"] - 0.5
            and tip["x"] + tip["width"] <= box["x"] + box["width"] + 0.5
            and tip["y"] >= box["y"] - 0.5
            and tip["y"] + tip["height"] <= box["y"] + box["height"] + 0.5
        )
        assert inside, (row, col, tip, box)


def check_gif_export(page) -> None:  # type: ignore[no-untyped-def]
    """The exported GIF has one frame per episode frame, each the viewer's overlay of that frame
    (as the page draws it now) above a caption band."""
    overlays = []
    for index in range(len(FRAMES)):
        scrub_to(page, index)
        overlays.append(canvas_pixels(page, "#view").astype(np.int64))
    with page.expect_download() as download_info:
        page.click("#export-gif")
    download = download_info.value
    assert download.suggested_filename == "overlay.gif"
    path = Path(download.path())
    assert path.read_bytes()[:6] == b"GIF89a"
    ok, animation = cv2.imreadanimation(str(path))
    assert ok
    frames = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB).astype(np.int64) for f in animation.frames]
    assert len(frames) == len(FRAMES)
    height, width = overlays[0].shape[:2]
    captions = []
    for index, frame in enumerate(frames):
        assert frame.shape == (height + LABEL_PX, width, 3)
        error = [np.abs(frame[:height] - overlay).mean() for overlay in overlays]
        assert error[index] < 6 and error[index] == min(error), (index, error)  # its own frame
        band = frame[height:]
        assert band.std() > 10  # a caption is written on it
        captions.append(band)
    assert any((captions[0] != band).any() for band in captions[1:])  # each frame its own text


INFERNO_RGB = cv2.cvtColor(
    cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_INFERNO),
    cv2.COLOR_BGR2RGB,
)[:, 0].astype(np.int64)  # [256, 3]: the server's colour map (/v1/visualize), not the page's copy


def set_control(page, selector: str, value: str) -> None:  # type: ignore[no-untyped-def]
    if selector == "#scale":
        page.select_option(selector, value)
        return
    page.eval_on_selector(
        selector, "(o, v) => { o.value = v; o.dispatchEvent(new Event('input')); }", value
    )


def check_overlay_colours(page, server: ServerProcess, frame: int) -> None:  # type: ignore[no-untyped-def]
    """At opacity 1 and absolute scale each patch of the overlay is painted with the colour map
    at that patch's probability (from the API): not merely "some pixels changed", so a colour
    map drawn reversed (or a patch drawn with another's value) shows. The controls are put back.
    """
    set_control(page, "#scale", "absolute")
    set_control(page, "#opacity", "1")
    view = canvas_pixels(page, "#view").astype(np.int64)
    set_control(page, "#opacity", "0.6")
    set_control(page, "#scale", "auto")
    probs = np.asarray(api_top_words(server, FRAMES[frame], "cow")["map"])  # [rows, cols]
    cell = view.shape[0] // probs.shape[0]
    centres = view[cell // 2 :: cell, cell // 2 :: cell]  # [rows, cols, 3]: one pixel a patch
    assert centres.shape[:2] == probs.shape
    index = np.floor(np.clip(probs, 0.0, 1.0) * 255 + 0.5).astype(int)  # as colour() rounds
    # the colour at that index or a neighbour (a probability on a rounding edge), within 2 levels
    candidates = np.stack([INFERNO_RGB[np.clip(index + k, 0, 255)] for k in (-1, 0, 1)])
    error = np.abs(candidates - centres[None]).max(axis=-1).min(axis=0)  # [rows, cols]
    assert (error <= 2).all(), (error.max(), probs[error > 2][:4], centres[error > 2][:4])


def test_inspector_scores_an_episode_and_shows_it(browser, server: ServerProcess) -> None:
    external: list[str] = []
    page = offline_page(browser, external)
    page.goto(server.url + "/")
    page.wait_for_selector("body[data-ready='true']")
    assert page.is_visible("#synthetic-banner")
    assert "SYNTHETIC" in page.inner_text("#synthetic-banner")
    assert "synthetic" in page.inner_text("#model-info")

    # the instruction is resolved through /v1/targets, and a non-object task is named as such
    page.fill("#instruction", "hunt a cow")
    page.wait_for_function("() => document.getElementById('resolved').textContent.includes('cow')")
    assert "object-centric" in page.inner_text("#resolved")
    page.fill("#instruction", "craft a wooden sword")
    page.wait_for_function(
        "() => document.getElementById('resolved').textContent.includes('not object-centric')"
    )
    page.fill("#instruction", "hunt a cow")
    assert page.get_attribute("#top-words", "max") == str(MAX_TOP_WORDS)  # read from the contract
    page.fill("#top-words", str(TOP_WORDS))

    page.set_input_files("#frames-input", [str(path) for path in FRAMES])
    page.wait_for_function("() => !document.getElementById('score-button').disabled")
    before_scoring = canvas_pixels(page, "#view")
    page.click("#score-button")
    page.wait_for_selector("body[data-scored='true']")
    page.wait_for_function(
        f"() => document.querySelectorAll('#mineclip-curve circle.point').length === {len(FRAMES)}",
        timeout=60_000,
    )
    assert "error" not in (page.get_attribute("#status", "class") or ""), page.inner_text("#status")
    assert page.locator("#focal-curve circle.point").count() == len(FRAMES)
    assert page.locator("#focal-curve line.marker").count() == 1

    # the overlay is drawn: scoring changed the frame's pixels, and each frame has its own map
    first = canvas_pixels(page, "#view")
    assert first.shape == (320, 512, 3)
    assert (first != before_scoring).any(axis=-1).mean() > 0.5
    marker_at_first = page.get_attribute("#focal-curve line.marker", "x1")
    scrub_to(page, 3)
    fourth = canvas_pixels(page, "#view")
    assert (first != fourth).any(axis=-1).mean() > 0.2
    assert page.get_attribute("#view", "data-frame") == "3"
    assert page.get_attribute("#focal-curve line.marker", "x1") != marker_at_first
    assert page.inner_text("#frame-label").startswith("4 / 6")

    # opacity and scale act on the overlay; the colour bar is a gradient whose labels follow
    page.eval_on_selector(
        "#opacity", "o => { o.value = '0'; o.dispatchEvent(new Event('input')); }"
    )
    bare = canvas_pixels(page, "#view")
    assert (bare != fourth).any(axis=-1).mean() > 0.5
    page.eval_on_selector(
        "#opacity", "o => { o.value = '0.6'; o.dispatchEvent(new Event('input')); }"
    )
    bar = canvas_pixels(page, "#colorbar").astype(np.int64)
    column = bar[:, bar.shape[1] // 2].sum(axis=-1)
    assert column[0] > column[-1] + 300  # bright at the top (high), dark at the bottom
    # the untrained tiny model's maps are faint: the page started in auto scale, and says why
    peak = max(max(map(max, r["map"])) for r in api_maps(server, "cow"))
    assert peak < 0.2
    assert page.input_value("#scale") == "auto"
    assert page.inner_text("#scale-note").startswith(
        f"The maps' highest probability is {peak:.3f}: shown in auto scale"
    )
    assert page.inner_text("#colorbar-low").startswith("auto ")
    assert page.inner_text("#colorbar-high") != "1"
    auto = canvas_pixels(page, "#view")
    page.select_option("#scale", "absolute")
    absolute = canvas_pixels(page, "#view")
    assert (absolute != auto).any(axis=-1).mean() > 0.2
    assert page.inner_text("#colorbar-low") == "0" and page.inner_text("#colorbar-high") == "1"
    assert page.inner_text("#scale-note") == ""  # the user's choice: no note over it
    page.select_option("#scale", "auto")
    # the instruction boxes' placeholders read as hints, not values; the flat curve is explained
    assert page.get_attribute("#instruction", "placeholder").startswith("type one, e.g.")
    assert page.get_attribute("#target", "placeholder").startswith("optional, e.g.")
    assert "1/32" in page.inner_text("#mineclip-note") and page.is_visible("#mineclip-note")
    check_overlay_colours(page, server, 3)

    # hovering a patch names its probability of the target and lists its top competing words
    box = page.locator("#view").bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] * 0.5 + 4, box["y"] + box["height"] * 0.5 + 4)
    assert re.fullmatch(r"patch \(5, 8\): p\(cow\) = 0\.\d{4}", page.inner_text("#hover-info"))
    check_tooltip(page, server, 3, 5, 8)
    scrub_to(page, 1)  # the reading follows the scrubber
    check_tooltip(page, server, 1, 5, 8)
    page.mouse.move(box["x"] + 40, box["y"] + 40)  # patch (1, 1)
    check_tooltip(page, server, 1, 1, 1)
    check_tooltip_leaves_the_patch_visible(page)

    # the exported CSV holds the rewards the API gives for the same frames, in frame order
    with page.expect_download() as download_info:
        page.click("#export-csv")
    rows = list(csv.DictReader(io.StringIO(Path(download_info.value.path()).read_text())))
    assert [row["name"] for row in rows] == [path.name for path in FRAMES]
    expected = api_rewards(server, "cow")
    assert len(set(expected)) == len(FRAMES)  # a shuffled row would show
    assert [float(row["focal_reward"]) for row in rows] == pytest.approx(expected, abs=1e-6)
    assert all(row["mineclip_reward"] != "" for row in rows)

    # the overlay animation, exported as a GIF by the page itself
    page.mouse.move(0, 0)  # no tooltip over the frames read below
    check_gif_export(page)

    # a screenshot of the whole page on the shipped frames: not blank
    scrub_to(page, 2)  # auto scale: the untrained tiny model's maps are faint
    page.mouse.move(box["x"] + box["width"] * 0.5 + 4, box["y"] + box["height"] * 0.5 + 4)
    check_tooltip(page, server, 2, 5, 8)  # the screenshot shows the hover's words
    shot = page.screenshot(full_page=True)
    image = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[0] > 400 and image.std() > 20
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 500
    assert external == []
    page.close()


def test_inspector_reads_gif_video_and_npz_episodes(
    browser, server: ServerProcess, tmp_path
) -> None:
    """An animated GIF (every frame, WebCodecs' ImageDecoder), a WebM video (sampled at
    4 frames/s) and NumPy arrays (.npz stored or deflated, .npy; parsed in JS) are split into
    frames in the browser and scored like files of frames; the arrays' frames exactly."""
    frames = [cv2.imread(str(path)) for path in FRAMES[:4]]  # BGR
    animation = cv2.Animation()
    animation.frames, animation.durations, animation.loop_count = frames, [100] * 4, 0
    gif = tmp_path / "episode.gif"
    assert cv2.imwriteanimation(str(gif), animation)
    webm = tmp_path / "episode.webm"
    writer = cv2.VideoWriter(str(webm), cv2.VideoWriter_fourcc(*"VP80"), 4, (256, 160))
    for frame in frames + frames:  # 8 frames at 4 frames/s: 2 s
        writer.write(frame)
    writer.release()
    rgb = np.stack([cv2.cvtColor(frame, cv2.COLOR_BGR2RGB) for frame in frames])
    np.savez(tmp_path / "stored.npz", frames=rgb)
    np.savez_compressed(tmp_path / "deflated.npz", rgb)  # its only array: arr_0
    np.save(tmp_path / "plain.npy", rgb)
    arrays = [tmp_path / name for name in ("stored.npz", "deflated.npz", "plain.npy")]
    expected = api_rewards(server, "cow", FRAMES[:4])
    external: list[str] = []
    page = offline_page(browser, external)
    page.goto(server.url + "/")
    page.wait_for_selector("body[data-ready='true']")
    page.fill("#target", "cow")
    for path, count in ((gif, 4), (webm, 8), *((array, 4) for array in arrays)):
        page.set_input_files("#frames-input", str(path))
        page.wait_for_function(  # this file's frames, not the last file's (also 4)
            "([prefix]) => document.getElementById('frame-label').textContent.startsWith(prefix)",
            arg=[f"1 / {count}: {path.name}"],
        )
        page.click("#score-button")
        page.wait_for_function(
            f"() => document.querySelectorAll('#focal-curve circle.point').length === {count}",
            timeout=60_000,
        )
        assert "error" not in (page.get_attribute("#status", "class") or "")
        if path.suffix in (".npz", ".npy"):
            values = page.eval_on_selector_all(
                "#focal-curve circle.point", "points => points.map(p => Number(p.dataset.value))"
            )
            assert values == pytest.approx(expected, abs=1e-6), path.name
    assert external == []
    page.close()


def test_inspector_refuses_a_zip_bomb_npz_within_its_cap(
    browser, server: ServerProcess, tmp_path
) -> None:
    """A 0.8 MB ``.npz`` whose deflated frames declare [1000, 512, 512, 3] (786 MB of zeros):
    the page inflates only the header and the frames it would read, sees that its 512 frames
    are past ``MAX_ARRAY_BYTES`` and says so, instead of inflating every byte (issue 26)."""
    bomb = zip_bomb(tmp_path / "bomb.npz", (1000, 512, 512, 3))
    assert bomb.stat().st_size < 2_000_000
    page = offline_page(browser, [])
    page.goto(server.url + "/")
    page.wait_for_selector("body[data-ready='true']")
    heap_before = page.evaluate("performance.memory.usedJSHeapSize")
    page.set_input_files("#frames-input", str(bomb))
    page.wait_for_selector("#status.error", timeout=60_000)
    message = page.text_content("#status") or ""
    assert "at most 268435456 are read" in message and "zip bomb" in message, message
    heap_after = page.evaluate("performance.memory.usedJSHeapSize")
    assert heap_after - heap_before < 64 * 1024 * 1024, (heap_before, heap_after)
    page.close()


def test_inspector_asks_for_the_api_key(browser, cache_dir: Path) -> None:
    keys = cache_dir / "api-keys"
    keys.write_text(API_KEY + "\n")
    locked = ServerProcess(cache_dir, args=("--auth-api-keys-file", str(keys)))
    locked.start(timeout_s=READY_TIMEOUT_S)
    try:
        external: list[str] = []
        page = offline_page(browser, external)
        page.goto(locked.url + "/")
        page.wait_for_selector("#api-key-form", state="visible")
        assert page.get_attribute("body", "data-ready") is None  # the model is not shown yet
        page.fill("#api-key-input", API_KEY)
        page.click("#api-key-save")
        page.wait_for_selector("body[data-ready='true']")
        assert page.is_hidden("#api-key-form")
        assert page.is_visible("#synthetic-banner")
        assert external == []
        page.close()
    finally:
        locked.stop()


def test_swagger_docs_work_offline_and_are_routes(browser, server: ServerProcess) -> None:
    external: list[str] = []
    page = offline_page(browser, external)
    page.goto(server.url + "/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
    assert "reward-service" in page.inner_text(".swagger-ui .info .title")
    page.get_by_text("/v1/rewards", exact=True).first.wait_for()
    assert external == []
    page.close()
    for path in ("/", "/inspector/inspector.js"):
        assert httpx.get(server.url + path, timeout=10).status_code == 200, path
    metrics = httpx.get(server.url + "/metrics", timeout=10).text
    for route in ("/docs", "/docs/assets/{name}", "/openapi.json", "/", "/inspector/{name}"):
        assert f'route="{route}"' in metrics, route
    assert 'route="unmatched"' not in metrics


def test_pages_allow_only_their_origin_and_refuse_framing(browser, server: ServerProcess) -> None:
    """``/``, ``/docs`` and their assets send a self-only CSP, nosniff and no-framing headers
    (the page keeps the API key in sessionStorage); a page of another origin that frames the
    inspector gets nothing (issue 26 item 7). The pages themselves still work under the policy:
    every other test here fails on a CSP violation."""
    for path in ("/", "/docs", "/inspector/npz.js", "/docs/assets/swagger-ui.css"):
        headers = httpx.get(server.url + path, timeout=10).headers
        policy = headers["content-security-policy"]
        assert "default-src 'self'" in policy and "frame-ancestors 'none'" in policy, path
        assert "'unsafe-inline'" not in policy, path
        assert headers["x-content-type-options"] == "nosniff", path
        assert headers["x-frame-options"] == "DENY", path
    page = browser.new_page()
    with page.expect_console_message(
        lambda message: "frame-ancestors" in message.text or "X-Frame-Options" in message.text,
        timeout=30_000,
    ) as refused:
        page.set_content(f'<iframe id="framed" src="{server.url}/"></iframe>')
    framed = [frame for frame in page.frames if frame.url.startswith(server.url)]
    rendered = [frame for frame in framed if frame.query_selector("#target") is not None]
    page.close()
    assert rendered == [], "the inspector rendered inside another origin's frame"
    assert "blocked" in refused.value.text, refused.value.text
