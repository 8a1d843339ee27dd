"""POST /v1/rewards: bad input is a 4xx error envelope that names the problem.

Part of the v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and, where
the ``api`` fixture says so, a real server; numbers are checked against the in-process engine.
"""

from __future__ import annotations

import pytest

from .conftest import Api
from .helpers import (
    HUGE,
    MSGPACK,
    SMALL,
    SMALL_BLOCK,
    SMALL_RAW,
    Case,
    assert_error,
    b64,
    bytes_body,
    json_body,
    packb,
    packed_body,
    png_bytes,
    png_claiming,
    raw_block,
)

REWARDS_ERRORS: dict[str, Case] = {
    "empty_frames_json": (
        json_body({"frames": [], "target": "cow"}),
        422,
        "invalid_input",
        ("frames",),
    ),
    "missing_frames_json": (json_body({"target": "cow"}), 422, "invalid_input", ("frames",)),
    "empty_frames_msgpack_list": (
        packed_body({"frames": [], "target": "cow"}),
        422,
        "invalid_input",
        ("frames", "empty"),
    ),
    "empty_frames_msgpack_block": (
        packed_body({"frames": {"data": b"", "shape": [0, 8, 8, 3]}, "target": "cow"}),
        422,
        "invalid_input",
        ("empty",),
    ),
    "missing_frames_msgpack": (packed_body({"target": "cow"}), 422, "invalid_input", ("frames",)),
    "undecodable_png": (
        json_body(
            {"frames": [{"png": b64(png_claiming(16, 16) + b"not pixels" * 8)}], "target": "cow"}
        ),
        422,
        "invalid_input",
        ("frames[0]", "decode", "png"),
    ),
    "not_a_png": (
        json_body({"frames": [{"png": b64(b"GIF89a" + bytes(64))}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0]", "not a png"),
    ),
    "not_a_jpeg": (
        json_body({"frames": [{"jpeg": b64(b"\x89PNG" + bytes(64))}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0]", "jpeg"),
    ),
    "undecodable_png_msgpack": (
        packed_body({"frames": [{"png": png_claiming(16, 16) + b"junk"}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0]", "png"),
    ),
    "bad_base64_png": (
        json_body({"frames": [{"png": "this is *not* base64!"}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0].png", "base64"),
    ),
    "bad_base64_raw": (
        json_body({"frames": [{"raw": "@@@@", "shape": [8, 8, 3]}], "target": "cow"}),
        422,
        "invalid_input",
        ("frames[0].raw", "base64"),
    ),
    "raw_bytes_shape_mismatch": (
        json_body({"frames": [{"raw": b64(bytes(100)), "shape": [8, 8, 3]}], "target": "cow"}),
        422,
        "invalid_input",
        ("100 bytes", "[8, 8, 3]"),
    ),
    "raw_bytes_shape_mismatch_msgpack_block": (
        packed_body({"frames": {"data": bytes(100), "shape": [1, 8, 8, 3]}, "target": "cow"}),
        422,
        "invalid_input",
        ("100 bytes", "shape"),
    ),
    "wrong_channel_count": (
        json_body(
            {"frames": [{"raw": b64(bytes(8 * 8 * 4)), "shape": [8, 8, 4]}], "target": "cow"}
        ),
        422,
        "invalid_input",
        ("3 channels",),
    ),
    "wrong_channel_count_msgpack_block": (
        packed_body({"frames": {"data": bytes(8 * 8 * 4), "shape": [1, 8, 8, 4]}, "target": "cow"}),
        422,
        "invalid_input",
        ("3 channels",),
    ),
    "two_dimensional_raw_shape": (
        json_body({"frames": [{"raw": b64(bytes(64)), "shape": [8, 8]}], "target": "cow"}),
        422,
        "invalid_input",
        ("shape",),
    ),
    "batch_shape_in_single_raw_frame": (
        packed_body({"frames": [{"raw": SMALL.tobytes(), "shape": [1, 8, 8, 3]}], "target": "cow"}),
        422,
        "invalid_input",
        ("[h, w, 3]",),
    ),
    "raw_without_shape": (
        json_body({"frames": [{"raw": SMALL_RAW["raw"]}], "target": "cow"}),
        422,
        "invalid_input",
        ("shape",),
    ),
    "two_encodings_in_one_frame": (
        json_body({"frames": [{**SMALL_RAW, "png": b64(png_bytes(SMALL))}], "target": "cow"}),
        422,
        "invalid_input",
        ("exactly one of png, jpeg or raw",),
    ),
    "not_object_centric": (
        json_body({"frames": [SMALL_RAW], "instruction": "craft a wooden sword"}),
        422,
        "not_object_centric",
        ("craft a wooden sword", "object-centric"),
    ),
    "not_object_centric_per_frame": (
        json_body(
            {"frames": [SMALL_RAW] * 2, "instructions": ["hunt a cow", "craft a wooden sword"]}
        ),
        422,
        "not_object_centric",
        ("craft a wooden sword",),
    ),
    "not_object_centric_msgpack": (
        packed_body({"frames": SMALL_BLOCK, "instruction": "craft a wooden sword"}),
        422,
        "not_object_centric",
        ("object-centric",),
    ),
    "instruction_and_target": (
        json_body({"frames": [SMALL_RAW], "instruction": "hunt a cow", "target": "cow"}),
        422,
        "invalid_input",
        ("exactly one of", "instruction", "target"),
    ),
    "no_instruction_or_target": (
        json_body({"frames": [SMALL_RAW]}),
        422,
        "invalid_input",
        ("exactly one of",),
    ),
    "instruction_and_target_msgpack": (
        packed_body({"frames": SMALL_BLOCK, "instruction": "hunt a cow", "targets": ["cow"]}),
        422,
        "invalid_input",
        ("exactly one of",),
    ),
    "targets_count_mismatch": (
        json_body({"frames": [SMALL_RAW], "targets": ["cow", "pig"]}),
        422,
        "invalid_input",
        ("2 targets", "1 frames"),
    ),
    "instructions_count_mismatch": (
        packed_body({"frames": raw_block([SMALL] * 3), "instructions": ["hunt a cow"]}),
        422,
        "invalid_input",
        ("1 instructions", "3 frames"),
    ),
    "empty_target": (
        json_body({"frames": [SMALL_RAW], "target": ""}),
        422,
        "invalid_input",
        ("empty",),
    ),
    "blank_instruction": (
        json_body({"frames": [SMALL_RAW], "instruction": "   "}),
        422,
        {"invalid_input", "not_object_centric"},
        ("instruction",),
    ),
    "unknown_kernel": (
        json_body({"frames": [SMALL_RAW], "target": "cow", "options": {"kernel": "gaussian_fat"}}),
        422,
        {"invalid_input", "unknown_option"},
        ("kernel", "gaussian"),
    ),
    "unknown_kernel_msgpack": (
        packed_body({"frames": SMALL_BLOCK, "target": "cow", "options": {"kernel": "box"}}),
        422,
        {"invalid_input", "unknown_option"},
        ("kernel",),
    ),
    "binarize_out_of_range": (
        json_body({"frames": [SMALL_RAW], "target": "cow", "options": {"binarize": 1.5}}),
        422,
        "invalid_input",
        ("binarize",),
    ),
    "vocabulary_without_competitors": (
        json_body({"frames": [SMALL_RAW], "target": "cow", "options": {"vocabulary": ["cow"]}}),
        422,
        "invalid_input",
        ("vocabulary",),
    ),
    "unknown_field": (
        json_body({"frames": [SMALL_RAW], "target": "cow", "colour": "red"}),
        422,
        "invalid_input",
        ("colour",),
    ),
    "unknown_option": (
        json_body({"frames": [SMALL_RAW], "target": "cow", "options": {"sigma": 2.0}}),
        422,
        "invalid_input",
        ("options.sigma",),
    ),
    "unknown_frame_field": (
        json_body({"frames": [{**SMALL_RAW, "dtype": "uint8"}], "target": "cow"}),
        422,
        "invalid_input",
        ("dtype",),
    ),
    "unknown_field_msgpack": (
        packed_body({"frames": SMALL_BLOCK, "target": "cow", "colour": "red"}),
        422,
        "invalid_input",
        ("colour",),
    ),
    "huge_png_header": (
        json_body({"frames": [{"png": b64(png_claiming(HUGE, HUGE))}], "target": "cow"}),
        413,
        "payload_too_large",
        ("frames[0]", "100000", "pixels"),
    ),
    "huge_png_header_msgpack": (
        packed_body({"frames": [{"png": png_claiming(HUGE, 200)}], "target": "cow"}),
        413,
        "payload_too_large",
        ("pixels",),
    ),
    "huge_raw_shape": (
        json_body({"frames": [{"raw": b64(bytes(3)), "shape": [HUGE, HUGE, 3]}], "target": "cow"}),
        413,
        "payload_too_large",
        ("pixels",),
    ),
    "huge_msgpack_block_shape": (
        packed_body({"frames": {"data": bytes(3), "shape": [1, HUGE, HUGE, 3]}, "target": "cow"}),
        413,
        "payload_too_large",
        ("pixels",),
    ),
    "text_content_type": (
        bytes_body(b'{"frames": [], "target": "cow"}', "text/plain"),
        415,
        "unsupported_media_type",
        ("text/plain",),
    ),
    "form_content_type": (
        bytes_body(b"target=cow", "application/x-www-form-urlencoded"),
        415,
        "unsupported_media_type",
        ("content-type",),
    ),
    "invalid_json": (
        bytes_body(b'{"frames": [{"png": ', "application/json"),
        422,
        "invalid_input",
        ("json",),
    ),
    "json_not_an_object": (bytes_body(b"[1, 2, 3]", "application/json"), 422, "invalid_input", ()),
    "invalid_msgpack": (bytes_body(b"\xc1\xc1", MSGPACK), 422, "invalid_input", ("msgpack",)),
    "truncated_msgpack": (
        bytes_body(packb({"frames": SMALL_BLOCK, "target": "cow"})[:-40], MSGPACK),
        422,
        "invalid_input",
        ("msgpack",),
    ),
    "msgpack_not_a_map": (bytes_body(packb([1, 2]), MSGPACK), 422, "invalid_input", ("map",)),
    "msgpack_block_data_as_text": (
        packed_body({"frames": {"data": "AAAA", "shape": [1, 1, 1, 3]}, "target": "cow"}),
        422,
        "invalid_input",
        ("bytes",),
    ),
}


@pytest.mark.parametrize("case", list(REWARDS_ERRORS.values()), ids=list(REWARDS_ERRORS))
def test_rewards_rejects_bad_input_with_envelope(api: Api, case: Case) -> None:
    request, status, code, needles = case
    assert_error(api.post("/v1/rewards", **request), status, code, *needles)
