"""Error messages a newcomer can act on (issue 16, "error messages"): no pydantic prefix, unknown
fields and choices list the valid ones, a PNG/JPEG sent under the other key names the right
key, and a data URI is accepted under its own key (and refused, naming the key, under another)."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from .conftest import Api
from .helpers import (
    MSGPACK,
    SMALL_RAW,
    assert_error,
    b64,
    frames,
    jpeg_bytes,
    packb,
    png_bytes,
)

FRAME = frames(1)[0]


def rewards(api: Api, body: dict[str, Any]) -> Any:
    return api.post("/v1/rewards", json=body)


def test_errors_messages_drop_pydantic_value_error_prefix(asgi_api: TestClient) -> None:
    response = rewards(asgi_api, {"frames": [SMALL_RAW], "target": "cow", "instruction": "hunt"})
    error = assert_error(response, 422, "invalid_input", "give exactly one of instruction")
    assert "Value error" not in error["message"]
    assert all("Value error" not in e["msg"] for e in error["details"]["errors"])
    assert error["message"].startswith("give exactly one of")


def test_errors_messages_drop_prefix_inside_a_frame(asgi_api: TestClient) -> None:
    response = rewards(asgi_api, {"frames": [{"png": "AAAA", "jpeg": "AAAA"}], "target": "cow"})
    error = assert_error(response, 422, "invalid_input", "frames.0", "exactly one of png")
    assert "Value error" not in error["message"]


@pytest.mark.parametrize(
    ("body", "needles"),
    [
        (
            {"frames": [SMALL_RAW], "target": "cow", "options": {"kernal": "gaussian"}},
            ("options.kernal", "unknown field 'kernal'", "did you mean 'kernel'?",
             "valid fields: kernel, argmax_mask, binarize, denoise"),
        ),
        (
            {"frames": [SMALL_RAW], "target": "cow", "tagret": "cow"},
            ("unknown field 'tagret'", "valid fields: instruction, instructions, target, targets"),
        ),
        (
            {"frames": [{"pgn": "AAAA"}], "target": "cow"},
            ("frames.0.pgn", "did you mean 'png'?", "valid fields: png, jpeg, raw, shape"),
        ),
    ],
    ids=["option", "top_level", "frame_key"],
)  # fmt: skip
def test_errors_messages_unknown_field_lists_the_valid_ones(
    asgi_api: TestClient, body: dict[str, Any], needles: tuple[str, ...]
) -> None:
    assert_error(rewards(asgi_api, body), 422, "invalid_input", *needles)


def test_errors_messages_unknown_field_in_msgpack_lists_the_valid_ones(
    asgi_api: TestClient,
) -> None:
    body = packb({"frames": [SMALL_RAW], "target": "cow", "options": {"retrun_maps": False}})
    response = asgi_api.post("/v1/rewards", content=body, headers={"Content-Type": MSGPACK})
    assert_error(response, 422, "invalid_input", "did you mean 'return_maps'?", "valid fields")


def test_errors_messages_unknown_kernel_lists_kernels_and_the_closest(asgi_api: TestClient) -> None:
    body = {"frames": [SMALL_RAW], "target": "cow", "options": {"kernel": "gausian"}}
    error = assert_error(
        rewards(asgi_api, body), 422, "invalid_input", "'gaussian_thin'", "'linear'",
        "got 'gausian'; did you mean 'gaussian'?",
    )  # fmt: skip
    assert error["details"]["errors"][0]["loc"] == ["options", "kernel"]


@pytest.mark.parametrize(
    ("key", "data", "right"),
    [("png", jpeg_bytes(FRAME), "jpeg"), ("jpeg", png_bytes(FRAME), "png")],
    ids=["jpeg_under_png", "png_under_jpeg"],
)
def test_errors_messages_image_under_the_wrong_key_names_the_right_one(
    asgi_api: TestClient, key: str, data: bytes, right: str
) -> None:
    response = rewards(asgi_api, {"frames": [{key: b64(data)}], "target": "cow"})
    error = assert_error(
        response, 422, "invalid_input", f"frames[0] is not a {key.upper()} file",
        f"send it under the '{right}' key",
    )  # fmt: skip
    assert error["details"]["detected"] == right


def test_errors_messages_garbage_under_png_suggests_no_key(asgi_api: TestClient) -> None:
    response = rewards(asgi_api, {"frames": [{"png": b64(b"GIF89a" + bytes(40))}], "target": "x"})
    error = assert_error(response, 422, "invalid_input", "is not a PNG file")
    assert "under the" not in error["message"]


@pytest.mark.parametrize(
    ("frame", "needles"),
    [
        ({"png": "data:image/jpeg;base64," + b64(jpeg_bytes(FRAME))},
         ("frames[0].png is a data URI of 'image/jpeg'", "send it under the 'jpeg' key")),
        ({"png": "data:image/gif;base64,R0lGODlh"},
         ("data URI of 'image/gif'", "PNG, JPEG or raw")),
        ({"png": "data:image/png," + "%89PNG"}, ("must carry base64 data",)),
    ],
    ids=["other_image_type", "unsupported_type", "not_base64"],
)  # fmt: skip
def test_errors_messages_data_uri_of_another_type_is_refused_by_name(
    asgi_api: TestClient, frame: dict[str, str], needles: tuple[str, ...]
) -> None:
    assert_error(rewards(asgi_api, {"frames": [frame], "target": "cow"}), 422, "invalid_input",
                 *needles)  # fmt: skip


def test_errors_messages_data_uri_frames_score_like_plain_base64(api: Api) -> None:
    """On both the in-process app and a real server: a data URI under its own key (or a generic
    image/* one) is the same frame as the plain base64."""
    png, jpeg = b64(png_bytes(FRAME)), b64(jpeg_bytes(FRAME))
    plain = rewards(api, {"frames": [{"png": png}, {"jpeg": jpeg}], "target": "cow"})
    assert plain.status_code == 200, plain.text
    uris = [
        {"png": "data:image/png;base64," + png},
        {"jpeg": "data:image/jpeg;base64," + jpeg},
        {"png": "data:image/*;base64," + png},
    ]
    answer = rewards(api, {"frames": uris, "target": "cow"})
    assert answer.status_code == 200, answer.text
    expected = [r["reward"] for r in plain.json()["results"]]
    got = [r["reward"] for r in answer.json()["results"]]
    assert got == [expected[0], expected[1], expected[0]]
    assert expected[0] != expected[1]  # a PNG and a lossy JPEG of it: distinct frames
