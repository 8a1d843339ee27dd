"""Frame validation and MineCLIP preprocessing (mineclip_reference README §4)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from reward_service.errors import InvalidInputError
from reward_service.models.preprocess import (
    MINECLIP_MEAN,
    MINECLIP_STD,
    frames_to_tensor,
    preprocess,
    resize_uint8,
)

H, W = 160, 256
MEAN = torch.tensor(MINECLIP_MEAN, dtype=torch.float32)
STD = torch.tensor(MINECLIP_STD, dtype=torch.float32)


def random_frames(*shape: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


def constant_frame(rgb: tuple[int, int, int], height: int = H, width: int = W) -> np.ndarray:
    return np.broadcast_to(np.array(rgb, dtype=np.uint8), (height, width, 3)).copy()


def normalised(rgb: tuple[int, int, int]) -> torch.Tensor:
    """The spec's formula in float32: ``(u8 / 255 − mean[c]) / std[c]`` → [3]."""
    return (torch.tensor(rgb, dtype=torch.float32) / 255.0 - MEAN) / STD


def reference_resize(frames: np.ndarray, size: tuple[int, int] = (H, W)) -> torch.Tensor:
    """Bilinear + antialias on the 0–255 float values: uint8 [N, h, w, 3] → float [N, 3, H, W]."""
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float()
    return F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)


def invalid(frames: object) -> str:
    with pytest.raises(InvalidInputError) as info:
        frames_to_tensor(frames)  # type: ignore[arg-type]
    assert info.value.code == "invalid_input"
    return info.value.message


# --- frames_to_tensor: accepted inputs ------------------------------------------------------


def test_frames_to_tensor_single_frame_gets_batch_axis() -> None:
    frame = random_frames(H, W, 3)
    tensor = frames_to_tensor(frame)
    assert tensor.shape == (1, H, W, 3)
    assert tensor.dtype == torch.uint8
    assert np.array_equal(tensor[0].numpy(), frame)


def test_frames_to_tensor_batch_is_zero_copy() -> None:
    frames = random_frames(4, H, W, 3)
    tensor = frames_to_tensor(frames)
    assert tensor.shape == (4, H, W, 3)
    assert np.shares_memory(tensor.numpy(), frames)


def test_frames_to_tensor_list_of_frames_is_stacked() -> None:
    frames = [random_frames(H, W, 3, seed=seed) for seed in range(3)]
    tensor = frames_to_tensor(frames)
    assert tensor.shape == (3, H, W, 3)
    for row, frame in enumerate(frames):
        assert np.array_equal(tensor[row].numpy(), frame)


def test_frames_to_tensor_accepts_torch_tensors() -> None:
    frames = torch.from_numpy(random_frames(2, H, W, 3))
    assert torch.equal(frames_to_tensor(frames), frames)
    assert torch.equal(frames_to_tensor(frames[0]), frames[:1])


def test_frames_to_tensor_accepts_list_of_torch_tensors() -> None:
    frames = torch.from_numpy(random_frames(2, H, W, 3))
    assert torch.equal(frames_to_tensor([frames[0], frames[1]]), frames)


def test_frames_to_tensor_non_contiguous_view_keeps_values() -> None:
    bgr = random_frames(2, H, W, 3)
    rgb_view = bgr[..., ::-1]  # cv2's BGR → RGB as a negative-stride view
    tensor = frames_to_tensor(rgb_view)
    assert np.array_equal(tensor.numpy(), rgb_view)


def test_frames_to_tensor_resizes_other_sizes_to_the_model_input() -> None:
    """Every input form is resized here, so a frame gets the same map alone or in a list."""
    big = random_frames(2, 320, 512, 3)
    assert frames_to_tensor(big).shape == (2, 160, 256, 3)
    assert frames_to_tensor(random_frames(1, 1, 3)).shape == (1, 160, 256, 3)
    alone = frames_to_tensor(big[0])
    mixed = frames_to_tensor([big[0], random_frames(160, 256, 3)])
    assert torch.equal(alone[0], mixed[0])


def test_frames_to_tensor_read_only_input_is_accepted_without_warnings() -> None:
    frames = random_frames(2, H, W, 3)
    view = np.frombuffer(frames.tobytes(), dtype=np.uint8).reshape(frames.shape)
    assert not view.flags.writeable
    assert np.array_equal(frames_to_tensor(view).numpy(), frames)


# --- frames_to_tensor: refusals -------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int64, np.uint16, np.bool_])
def test_frames_to_tensor_rejects_non_uint8_dtype(dtype: type) -> None:
    message = invalid(np.zeros((1, H, W, 3), dtype=dtype))
    assert "uint8" in message
    assert "dtype" in message


def test_frames_to_tensor_rejects_float_torch_tensor() -> None:
    message = invalid(torch.zeros(1, H, W, 3))
    assert "uint8" in message
    assert "torch.float32" in message


def test_frames_to_tensor_rejects_float_list() -> None:
    assert "uint8" in invalid([np.zeros((H, W, 3), dtype=np.float32)] * 2)


@pytest.mark.parametrize("channels", [1, 2, 4])
def test_frames_to_tensor_rejects_wrong_channel_count(channels: int) -> None:
    message = invalid(np.zeros((2, H, W, channels), dtype=np.uint8))
    assert "[N, H, W, 3]" in message
    assert f"[2, {H}, {W}, {channels}]" in message


def test_frames_to_tensor_rejects_single_frame_with_four_channels() -> None:
    assert f"[1, {H}, {W}, 4]" in invalid(np.zeros((H, W, 4), dtype=np.uint8))


def test_frames_to_tensor_rejects_channels_first() -> None:
    assert "channels last" in invalid(np.zeros((2, 3, H, W), dtype=np.uint8))


@pytest.mark.parametrize("shape", [(H, W), (W,), (), (2, 2, H, W, 3)])
def test_frames_to_tensor_rejects_wrong_rank(shape: tuple[int, ...]) -> None:
    message = invalid(np.zeros(shape, dtype=np.uint8))
    assert "[N, H, W, 3]" in message
    assert "got shape" in message


def test_frames_to_tensor_rejects_empty_batch() -> None:
    assert "empty" in invalid(np.zeros((0, H, W, 3), dtype=np.uint8))
    assert "empty" in invalid(torch.zeros(0, H, W, 3, dtype=torch.uint8))


def test_frames_to_tensor_rejects_empty_list() -> None:
    assert "empty" in invalid([])


@pytest.mark.parametrize("shape", [(1, 0, W, 3), (1, H, 0, 3), (0, W, 3)])
def test_frames_to_tensor_rejects_empty_side(shape: tuple[int, ...]) -> None:
    assert "empty side" in invalid(np.zeros(shape, dtype=np.uint8))


def test_frames_to_tensor_rejects_bad_frame_in_mixed_list() -> None:
    frames = [random_frames(H, W, 3), np.zeros((80, 128), dtype=np.uint8)]
    message = invalid(frames)
    assert "each frame must be uint8 [H, W, 3]" in message
    assert "[80, 128]" in message


def test_frames_to_tensor_rejects_float_frame_in_mixed_list() -> None:
    frames = [random_frames(H, W, 3), np.zeros((80, 128, 3), dtype=np.float32)]
    assert "float32" in invalid(frames)


# --- preprocess -----------------------------------------------------------------------------


def test_preprocess_output_shape_and_dtype() -> None:
    x = preprocess(frames_to_tensor(random_frames(3, H, W, 3)))
    assert x.shape == (3, 3, H, W)
    assert x.dtype == torch.float32


@pytest.mark.parametrize("rgb", [(0, 0, 0), (255, 255, 255), (10, 100, 200), (85, 83, 78)])
def test_preprocess_constant_frame_matches_formula(rgb: tuple[int, int, int]) -> None:
    x = preprocess(frames_to_tensor(constant_frame(rgb)))
    expected = normalised(rgb).view(1, 3, 1, 1).expand(1, 3, H, W)
    torch.testing.assert_close(x, expected, atol=1e-6, rtol=0)


def test_preprocess_matches_formula_pixel_by_pixel() -> None:
    frames = random_frames(2, H, W, 3, seed=1)
    x = preprocess(frames_to_tensor(frames))
    u8 = torch.from_numpy(frames).float().permute(0, 3, 1, 2)  # [N, 3, H, W]
    expected = (u8 / 255.0 - MEAN.view(1, 3, 1, 1)) / STD.view(1, 3, 1, 1)
    torch.testing.assert_close(x, expected, atol=1e-6, rtol=0)
    # channel c of output pixel (i, j) comes from frame[:, i, j, c] (RGB, row-major)
    pixel = tuple(int(v) for v in frames[1, 7, 200])
    assert float(x[1, 2, 7, 200]) == pytest.approx(float(normalised(pixel)[2]), abs=1e-6)


def test_preprocess_does_not_modify_input() -> None:
    frames = frames_to_tensor(random_frames(1, H, W, 3))
    before = frames.clone()
    preprocess(frames)
    assert torch.equal(frames, before)


def test_preprocess_resizes_320x512_bilinear_antialias() -> None:
    frames = random_frames(2, 320, 512, 3, seed=2)
    x = preprocess(torch.from_numpy(frames))  # preprocess's own resize (float, not rounded)
    assert x.shape == (2, 3, H, W)
    expected = (reference_resize(frames) / 255.0 - MEAN.view(1, 3, 1, 1)) / STD.view(1, 3, 1, 1)
    torch.testing.assert_close(x, expected, atol=1e-5, rtol=0)
    # antialiasing averages: not the same as plain bilinear sampling of a noisy image
    plain = F.interpolate(
        torch.from_numpy(frames).permute(0, 3, 1, 2).float(),
        size=(H, W),
        mode="bilinear",
        align_corners=False,
    )
    plain = (plain / 255.0 - MEAN.view(1, 3, 1, 1)) / STD.view(1, 3, 1, 1)
    assert (x - plain).abs().max() > 1e-2


@pytest.mark.parametrize(("height", "width"), [(320, 512), (80, 128), (333, 500), (160, 255)])
def test_preprocess_resized_constant_frame_stays_constant(height: int, width: int) -> None:
    rgb = (10, 100, 200)
    x = preprocess(frames_to_tensor(constant_frame(rgb, height, width)))
    assert x.shape == (1, 3, H, W)
    expected = normalised(rgb).view(1, 3, 1, 1).expand(1, 3, H, W)
    torch.testing.assert_close(x, expected, atol=1e-5, rtol=0)


def test_preprocess_custom_size() -> None:
    x = preprocess(frames_to_tensor(random_frames(1, H, W, 3)), size=(80, 128))
    assert x.shape == (1, 3, 80, 128)


# --- mixed-size lists -----------------------------------------------------------------------


def test_frames_to_tensor_mixed_size_list_is_resized() -> None:
    native = random_frames(H, W, 3, seed=3)
    large = random_frames(320, 512, 3, seed=4)
    small = constant_frame((10, 100, 200), 90, 140)
    tensor = frames_to_tensor([native, large, small])
    assert tensor.shape == (3, H, W, 3)
    assert tensor.dtype == torch.uint8
    assert np.array_equal(tensor[0].numpy(), native)  # already 160×256: unchanged
    expected_large = reference_resize(large[None])[0].permute(1, 2, 0).round().clamp(0, 255)
    assert np.array_equal(tensor[1].numpy(), expected_large.to(torch.uint8).numpy())
    assert np.array_equal(tensor[2].numpy(), constant_frame((10, 100, 200)))


def test_frames_to_tensor_mixed_size_list_then_preprocess() -> None:
    frames = [constant_frame((0, 128, 255)), constant_frame((0, 128, 255), 320, 512)]
    x = preprocess(frames_to_tensor(frames))
    expected = normalised((0, 128, 255)).view(1, 3, 1, 1).expand(2, 3, H, W)
    torch.testing.assert_close(x, expected, atol=1e-6, rtol=0)


def test_resize_uint8_shape_and_constant() -> None:
    out = resize_uint8(constant_frame((7, 8, 9), 321, 499))
    assert out.shape == (H, W, 3)
    assert out.dtype == np.uint8
    assert np.array_equal(out, constant_frame((7, 8, 9)))


@pytest.mark.parametrize(
    "frame",
    [
        np.zeros((H, W), dtype=np.uint8),
        np.zeros((H, W, 4), dtype=np.uint8),
        np.zeros((H, W, 3), dtype=np.float32),
    ],
    ids=["2d", "4-channels", "float"],
)
def test_resize_uint8_rejects_bad_frame(frame: np.ndarray) -> None:
    with pytest.raises(InvalidInputError, match=r"each frame must be uint8 \[H, W, 3\]"):
        resize_uint8(frame)
