"""COPL's focal reward: how much of the target's confidence sits near the centre of the view.

``r = mean over the H×W patches of (m · K)``, where ``m`` is the target's probability map
(optionally masked to patches where the target is the most likely word, and binarised) and ``K`` a
kernel peaking at the centre. Rewarding centred confidence makes the agent turn towards and
approach the object. Everything is computed in float64 and returned as float32, as COPL does
(``FocalPPOWorker``), so rewards match the reference to ~1e-8.
"""

from __future__ import annotations

import numpy as np

from ..options import KERNELS, KernelName, check_kernel

__all__ = ["KERNELS", "KernelName", "focal_kernel", "focal_rewards"]


def focal_kernel(name: str, grid: tuple[int, int] = (10, 16)) -> np.ndarray:
    """The reward kernel on the patch grid, float64 [H, W].

    ``gaussian``: σ = (W/3, H/3), normalised to max 1 (the default); ``gaussian_thin``: σ = (W/5,
    H/5); ``linear``: ``1 − distance`` to the centre in grid-relative units (not normalised, max
    0.941 on 10×16, as in COPL); ``none``: all ones (the plain mean of the map).

    Example:
        >>> k = focal_kernel("gaussian")
        >>> k.shape, round(float(k.max()), 6), round(float(k[0, 0]), 4)
        ((10, 16), 1.0, 0.1226)
    """
    height, width = grid
    x = np.arange(width, dtype=np.float64) + 0.5  # patch centres
    y = np.arange(height, dtype=np.float64) + 0.5
    xx, yy = np.meshgrid(x, y)  # [H, W]
    if name in ("gaussian", "gaussian_thin"):
        divisor = 3.0 if name == "gaussian" else 5.0
        sigma_x, sigma_y = width / divisor, height / divisor
        kernel = np.exp(
            -((xx - width / 2) ** 2 / (2 * sigma_x**2) + (yy - height / 2) ** 2 / (2 * sigma_y**2))
        )
        return kernel / kernel.max()
    if name == "linear":
        return 1.0 - np.sqrt((xx / width - 0.5) ** 2 + (yy / height - 0.5) ** 2)
    if name == "none":
        return np.ones((height, width), dtype=np.float64)
    check_kernel(name)  # raises UnknownOptionError naming the kernels
    raise AssertionError(f"kernel {name!r} is listed in options.KERNELS but not defined here")


def focal_rewards(
    prob_maps: np.ndarray,
    kernel: np.ndarray,
    *,
    argmax_masks: np.ndarray | None = None,
    binarize: float | None = None,
) -> np.ndarray:
    """Focal reward per frame.

    Args:
        prob_maps: [N, H, W] target probability per patch.
        kernel: [H, W] from :func:`focal_kernel`.
        argmax_masks: [N, H, W] bool; when given, patches where the target is not the most
            likely word count as 0 (COPL ``--ir_argmax``).
        binarize: threshold b > 0: values above b become 1, below b become 0; a value exactly
            equal to b is kept (COPL ``--ir_binary``). ``None`` or 0 disables it.

    Returns:
        float32 [N]. The input is never modified.
    """
    maps = np.array(prob_maps, dtype=np.float64, copy=True)  # [N, H, W]
    if argmax_masks is not None:
        maps = maps * argmax_masks
    if binarize:
        above, below = maps > binarize, maps < binarize
        maps[above] = 1.0
        maps[below] = 0.0
    return (maps * kernel).mean(axis=(1, 2)).astype(np.float32)
