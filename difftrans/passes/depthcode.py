"""The seed's RGB-encoded depth (Green, GDC 2004): fog thickness from depths summed in 8-bit
colour channels, with or without dithering.

Without floating-point blending, each volume face writes its depth as an integer of ``bits`` bits
spread over the R, G, B channels of an A8R8G8B8 target (``bits/3`` per channel), additive blending
sums the faces, and the unused high bits of each channel are the headroom for the carries: with
b/3 bits per channel, up to 2^(8 − b/3) faces can be summed before a channel overflows (the
"precision vs depth complexity trade-off": 12, 15, 18 or 21 bits). Quantising depths over a deep
frustum makes thickness bands of one quantisation step; dithering (adding uniform noise before
rounding) trades the bands for noise.

Conventions: depths in mm over [near, far]; NumPy arrays; results in mm.
"""

from __future__ import annotations

import numpy as np

from ..errors import FieldError

__all__ = ["quantize_depth", "encoded_thickness", "max_depth_complexity", "channel_bits"]


def channel_bits(bits: int) -> int:
    """Bits of depth per colour channel (bits must be 3·k with 3 ≤ k ≤ 8)."""
    if bits % 3 or not 9 <= bits <= 24:
        raise FieldError("bits", f"RGB-encoded depth uses 3 channels, so bits must be a multiple of "
                         f"3 from 9 to 24, got {bits}.")
    return bits // 3


def max_depth_complexity(bits: int) -> int:
    """How many faces can be summed before an 8-bit channel overflows."""
    return 2 ** (8 - channel_bits(bits))


def quantize_depth(depth, bits: int, near: float, far: float, dither: bool = False,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """Integer codes of depths (round to nearest, or floor(x + U[0, 1)) with ``dither``)."""
    levels = 2**bits - 1
    x = np.clip((np.asarray(depth, float) - near) / (far - near), 0.0, 1.0) * levels
    if dither:
        rng = rng or np.random.default_rng(0)
        return np.floor(x + rng.random(x.shape)).astype(np.int64)
    return np.floor(x + 0.5).astype(np.int64)


def encoded_thickness(ts: np.ndarray, enter: np.ndarray, limit: np.ndarray, bits: int, near: float,
                      far: float, dither: bool = False, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Thickness from per-face depths summed as RGB8 codes.

    Args:
        ts: [N, K] crossing distances along each ray (inf-padded), mm.
        enter: [N, K] front-face flags.
        limit: [N] opaque depth that clamps every crossing (the intersection solution), mm.

    Returns:
        (thickness [N] mm, overflow [N] bool: a channel sum exceeded 255, the decoded value is
        then what the 8-bit target holds — wrapped around).
    """
    cb = channel_bits(bits)
    rng = np.random.default_rng(seed)
    finite = np.isfinite(ts)
    d = np.minimum(np.where(finite, ts, 0.0), limit[:, None])
    q = quantize_depth(d, bits, near, far, dither, rng)
    step = (far - near) / (2**bits - 1)
    sums = []
    overflow = np.zeros(len(ts), bool)
    for faces in (finite & ~enter, finite & enter):  # back, front
        code = np.where(faces, q, 0)
        total = np.zeros(len(ts), np.int64)
        for c in range(3):  # R holds the high bits, B the low bits; each channel sums with carry room
            chan = (code >> (cb * (2 - c))) & ((1 << cb) - 1)
            s = chan.sum(1)
            overflow |= s > 255
            total += (s % 256) << (cb * (2 - c))
        sums.append(total)
    return (sums[0] - sums[1]) * step, overflow
