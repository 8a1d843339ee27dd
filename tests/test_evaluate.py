"""``reward-service evaluate`` end to end against a real server (the tiny OpenCLIP arch at the
episodes' 240×320, synthetic weights), and its answers to bad input."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from reward_service.backends.openclip import TINY_ARCH
from reward_service.cli import main
from reward_service.evaluation.metrics import pointing_hits
from reward_service.labelled.episodes import load_labelled, patch_fractions
from reward_service.testing import ServerProcess, free_port

FIXTURE = Path(__file__).parent / "data" / "vizdoom"
READY_TIMEOUT_S = 300.0  # a cold start computes the vocabulary's prompt ensembles


def served_maps(url: str, frames: np.ndarray, word: str) -> np.ndarray:
    """The maps straight from /v1/rewards, without evaluate's client."""
    body = {
        "frames": [
            {"raw": base64.b64encode(f.tobytes()).decode(), "shape": list(f.shape)} for f in frames
        ],
        "target": word,
        "options": {"return_maps": True},
    }
    response = httpx.post(f"{url}/v1/rewards", json=body, timeout=120)
    assert response.status_code == 200, response.text
    return np.array([r["map"] for r in response.json()["results"]])


@pytest.mark.slow
def test_evaluate_end_to_end_against_a_real_openclip_server(tmp_path: Path, capsys):
    cache = tmp_path / "cache"
    cache.mkdir()
    args = ("--backend", f"openclip:{TINY_ARCH}", "--input-size", "240x320")
    server = ServerProcess(cache, args=args, preset="attn").start(timeout_s=READY_TIMEOUT_S)
    out = tmp_path / "report"
    try:
        code = main([
            "evaluate", str(FIXTURE / "held_out"), "--url", server.url, "--output", str(out),
            "--prior-from", str(FIXTURE / "train"), "--cache-dir", str(cache), "--no-progress",
        ])  # fmt: skip
        episodes = {
            (word, scenario): load_labelled(FIXTURE / "held_out" / f"{scenario}-0-0.npz")
            for word, scenario in [
                ("cacodemon", "rocket_basic"),
                ("medkit", "health_gathering_supreme"),
            ]
        }
        direct = {key: served_maps(server.url, e.frames, key[0]) for key, e in episodes.items()}
    finally:
        server.stop()
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["model"]["name"] == f"openclip:{TINY_ARCH}" and report["model"]["grid"] == [
        15,
        20,
    ]
    assert report["items"] == 12 and set(report["words"]) == {"cacodemon", "medkit"}
    assert report["words"]["cacodemon"]["scenarios"] == ["rocket_basic"]
    assert (
        report["prior"]["source"] == str(FIXTURE / "train") and report["prior_missing_words"] == []
    )
    assert report["held_out_only_words"] == []  # from the manifest one folder above held_out
    # the synthetic baseline is a server evaluate started: the same architecture and input
    # size on synthetic:0, i.e. the very weights under test here, so it scores the same
    assert report["synthetic_model"]["name"] == report["model"]["name"]
    overall = report["overall"]
    for metric in ("pointing", "auroc", "iou", "spearman"):
        assert overall["synthetic"][metric] == pytest.approx(overall["model"][metric], abs=1e-6)
        assert overall["chance"][metric] is not None
    assert 0.0 <= overall["model"]["pointing"] <= 1.0 and 0.0 < overall["model"]["auroc"] < 1.0
    # each word's pointing, recomputed from maps fetched directly (the medkit's is not 0 here)
    for (word, scenario), episode in episodes.items():
        classes = {"cacodemon": {"Cacodemon"}, "medkit": {"CustomMedikit"}}[word]
        masks = [episode.mask(t, classes) for t in range(6)]
        truth = np.stack([patch_fractions(mask, (15, 20)) for mask in masks])
        visible = truth.reshape(6, -1).max(axis=1) > 0
        expected = pointing_hits(direct[word, scenario][visible], truth[visible]).mean()
        assert report["words"][word]["model"]["pointing"] == pytest.approx(expected), word
    assert report["words"]["medkit"]["model"]["pointing"] > 0
    figure = cv2.imread(str(out / "report.png"))
    assert figure is not None and figure.shape[1] == 1280 and figure.shape[0] > 440
    printed = capsys.readouterr().out
    assert "overall        synthetic pointing" in printed and "wrote" in printed


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--words", "unicorn"], "the word table has no object 'unicorn'"),
        ([], "cannot reach the service at http://127.0.0.1:"),
    ],
)
def test_evaluate_bad_input_is_one_error_line(tmp_path: Path, capsys, extra, message):
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    argv = ["evaluate", str(FIXTURE), "--url", url, "--no-synthetic-baseline", "--no-progress"]
    assert main([*argv, "--output", str(tmp_path), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err


def test_evaluate_refuses_a_folder_without_labelled_episodes(tmp_path: Path, capsys):
    np.savez(tmp_path / "plain.npz", frames=np.zeros((2, 8, 8, 3), np.uint8))
    argv = ["evaluate", str(tmp_path), "--url", "http://127.0.0.1:9", "--no-progress"]
    assert main(argv) == 2
    assert "not a labelled episode" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["evaluate", str(tmp_path / "empty"), "--url", "http://127.0.0.1:9"]) == 2
    assert "no labelled episodes" in capsys.readouterr().err
