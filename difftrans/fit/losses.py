"""Fitting losses: image error over the object pixels of every training light, in a chosen space.

``kind``:

* ``lab``: **what the score measures** — the squared CIELAB distance (ΔE*ab²) after the
  score's display transform, per light: x·k_l clipped to [0, 1] (a smooth clip,
  :func:`soft_clip`, so that an overshooting pixel keeps a gradient), linear sRGB → XYZ → L*a*b*
  (:func:`lab`, the constants of :func:`difftrans.metrics.linear_srgb_to_lab`), with k_l the
  exposure of light l from its training truth (:func:`difftrans.estimate.combined_exposure`, as the
  score's from its reference). With two independent training renders a, b the loss is the
  dual-buffer product ⟨f(m) − f(a), f(m) − f(b)⟩ (Deng et al. 2022), the score's debiased error on
  the training lights: it equals |f(m) − (f(a) + f(b))/2|² − |f(a) − f(b)|²/4, so the fit's
  residuals are against the mean of the encoded halves and the second term is a constant offset
  (:func:`encoded_targets`). The loss is normalised by Σ weight (not × 3): its value is the
  debiased mean ΔE*ab² of the training pixels, √ of it a debiased RMS ΔE*ab;
* ``log`` (default): squared error of log(1 + k·L), k = one exposure from the ground truth —
  close to how a display and the eye compress radiance, without clipping (gradients everywhere).
  It is the default because it measured better held out than ``lab`` (the converged table on the
  skin sphere ring: cross-validated look 0.82 against 0.74; see :mod:`difftrans.defaults`);
* ``srgb``: squared error of a smooth display encoding (k·L)^(1/2.2) (a gradient-safe gamma);
* ``l2``: squared error of linear radiance scaled by k (what RMSE measures);
* ``flip``: a FLIP-like perceptual loss: the ``srgb`` error plus an edge term (squared error of
  horizontal and vertical image differences), since FLIP weighs edge and point differences.

Conventions: predictions and targets ``[L, H, W, 3]`` linear radiance; ``weight`` ``[H, W]`` object
coverage in [0, 1] (silhouette pixels count by their coverage), or ``[L, H, W]`` per light (a
light with weight 0 is left out of the fit: cross-validation folds hold their scored lights out
this way, so every fold has the same shapes and reuses one compiled step); the exposure is fixed
for the whole fit: ``[L]`` per light for ``lab``, a scalar for the others (1 / the targets' 99th
percentile on the object, :func:`exposure_of`). Targets are encoded once per fit
(:func:`encoded_targets`); residuals compare the encoded prediction with them. A smoothness
regulariser on ramps (squared second differences along the ramp axis) is optional.
"""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError, InputError
from ..render.constraints import MonotoneDecreasing, MonotoneIncreasing
from ..render.numerics import safe_sqrt

__all__ = ["LOSSES", "exposure_of", "light_exposures", "encode", "encoded_targets", "image_loss",
           "ramp_smoothness", "ramp_residuals", "residuals", "loss_norm", "lab", "soft_clip",
           "SOFT_CLIP_SHARPNESS"]

LOSSES = ("lab", "log", "srgb", "l2", "flip")
#: sharpness k of :func:`soft_clip`: it departs from min(y, 1) by at most ln 2 / k (0.014 at
#: y = 1, under 2e-4 below y = 0.9), and an overshoot to y = 1.1 keeps e^(−5) of its gradient
SOFT_CLIP_SHARPNESS = 50.0
_DELTA = 6.0 / 29.0


@lru_cache(maxsize=1)
def _lab_constants() -> tuple[np.ndarray, np.ndarray]:
    """(linear sRGB → XYZ matrix, the D65 white's XYZ) from colour-science, the library the
    score's CIELAB uses (:func:`difftrans.metrics.linear_srgb_to_lab`)."""
    import warnings

    import colour

    cs = colour.RGB_COLOURSPACES["sRGB"]
    with colour.domain_range_scale("reference"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        white = colour.xy_to_XYZ(cs.whitepoint)
    return np.asarray(cs.matrix_RGB_to_XYZ, np.float32), np.asarray(white, np.float32)


def soft_clip(y, sharpness: float = SOFT_CLIP_SHARPNESS):
    """A smooth min(max(y, 0), 1): y − softplus(k (y − 1)) / k for y ≥ 0 (the same function as
    1 − softplus(k (1 − y)) / k, written so that a dark pixel is y minus a tiny correction, not a
    difference of two numbers near 1: float32 keeps its relative precision; see
    SOFT_CLIP_SHARPNESS)."""
    y = jnp.maximum(y, 0.0)
    return y - jax.nn.softplus(sharpness * (y - 1.0)) / sharpness


def lab(rgb):
    """CIE L*a*b* (L* in [0, 100]) of linear sRGB ``[..., 3]`` with white = 1, as
    :func:`difftrans.metrics.linear_srgb_to_lab` (colour-science, D65), in JAX: differentiable,
    the cube root replaced below (6/29)³ by CIE's linear segment (finite slope at black)."""
    m, white = _lab_constants()
    xyz = jnp.einsum("...c,kc->...k", rgb, jnp.asarray(m)) / jnp.asarray(white)
    # CIE's f(t): t^(1/3) above δ³, t / (3δ²) + 4/29 below (the cube root taken of a safe value)
    cube = jnp.cbrt(jnp.maximum(xyz, _DELTA ** 3))
    f = jnp.where(xyz > _DELTA ** 3, cube, xyz / (3.0 * _DELTA ** 2) + 4.0 / 29.0)
    return jnp.stack([116.0 * f[..., 1] - 16.0, 500.0 * (f[..., 0] - f[..., 1]),
                      200.0 * (f[..., 1] - f[..., 2])], axis=-1)


def light_exposures(targets: np.ndarray, weight: np.ndarray, halves=None) -> np.ndarray:
    """[L] the ``lab`` loss's exposure per light: :func:`difftrans.estimate.combined_exposure` of
    its two training halves (or of ``targets`` twice), as the score's from its two references."""
    from .. import estimate as E

    if halves is None:
        halves = (targets, targets)
    a, b = (np.asarray(h) for h in halves)
    return np.asarray([E.combined_exposure(a[i], b[i], weight) for i in range(a.shape[0])], np.float32)


def exposure_of(targets: np.ndarray, weight: np.ndarray) -> float:
    """1 / the 99th percentile of the targets' max channel over the object (fixed exposure).

    Raises:
        ValueError: empty mask or all-black ground truth.
    """
    m = np.asarray(weight) > 0
    if not m.any():
        raise FieldError("mask", "the object covers no pixel of the image; nothing to fit.")
    vals = np.asarray(targets)[:, m].max(axis=-1)
    p = float(np.percentile(vals, 99))
    if not np.isfinite(p) or p <= 0:
        raise InputError("ground truth: the training images are black on the object; check the "
                         "lights (intensity, position) and the material.")
    return 1.0 / p


def encode(x, kind: str, exposure):
    """The space a loss compares in (elementwise; ``lab`` per pixel, with ``exposure`` [L] for
    ``x`` [L, H, W, 3], or a scalar)."""
    if kind == "lab":
        k = jnp.asarray(exposure)
        k = k.reshape(k.shape + (1,) * (jnp.ndim(x) - k.ndim)) if k.ndim else k
        return lab(soft_clip(x * k))
    y = x * exposure
    if kind == "log":
        return jnp.log1p(jnp.maximum(y, 0.0))
    if kind in ("srgb", "flip"):
        # (y + ε)^(1/2.2) − ε^(1/2.2): the gamma curve with a finite slope at 0
        eps = 1e-3
        return jnp.power(jnp.maximum(y, 0.0) + eps, 1.0 / 2.2) - eps ** (1.0 / 2.2)
    if kind == "l2":
        return y
    raise FieldError("loss", f"use one of {', '.join(LOSSES)}, got {kind!r}.")


def _light_weights(weight, n_lights: int):
    """[L, H, W] weights from [H, W] (shared) or [L, H, W]."""
    w = jnp.asarray(weight)
    return jnp.broadcast_to(w, (n_lights,) + w.shape[-2:]) if w.ndim == 2 else w


def encoded_targets(targets, kind: str, exposure, halves=None, weight=None):
    """(encoded target [L, H, W, 3], offset): what the residuals compare with, and the constant
    the loss subtracts so that it is the dual-buffer product of the halves (``lab`` with
    ``halves``: mean of the encoded halves, offset Σ w |f(a) − f(b)|²/4 / Σ w over ``weight``
    [L, H, W] or [H, W]); otherwise the encoded ``targets`` and 0."""
    if halves is None or kind != "lab":
        return encode(jnp.asarray(targets), kind, exposure), jnp.float32(0.0)
    fa, fb = (encode(jnp.asarray(h), kind, exposure) for h in halves)
    w = _light_weights(weight, fa.shape[0])
    gap = 0.25 * jnp.sum((fa - fb) ** 2, axis=-1)
    return 0.5 * (fa + fb), jnp.sum(w * gap) / loss_norm(w, fa.shape, kind)


def residuals(pred, target, weight, kind: str, exposure, encoded: bool = False):
    """Per-pixel residuals [L, H, W, 3] (times √weight), whose sum of squares over
    :func:`loss_norm` is the loss (``flip`` adds the edge residuals, concatenated). ``encoded``:
    ``target`` is already :func:`encoded_targets`'s."""
    w = safe_sqrt(_light_weights(weight, pred.shape[0]))[..., None]
    a = encode(pred, kind, exposure)
    b = target if encoded else encode(target, kind, exposure)
    r = (a - b) * w
    if kind != "flip":
        return r.reshape(-1)
    d = a - b
    dx = (d[:, :, 1:] - d[:, :, :-1]) * w[:, :, 1:]
    dy = (d[:, 1:] - d[:, :-1]) * w[:, 1:]
    return jnp.concatenate([r.reshape(-1), dx.reshape(-1), dy.reshape(-1)])


def image_loss(pred, target, weight, kind: str, exposure, encoded: bool = False, offset=0.0):
    """Mean squared residual over the weighted object pixels of every light (and channel, except
    ``lab``, whose value is ΔE*ab²), minus ``offset`` (see :func:`encoded_targets`)."""
    r = residuals(pred, target, weight, kind, exposure, encoded)
    return jnp.sum(r * r) / loss_norm(weight, pred.shape, kind) - offset


def loss_norm(weight, shape, kind: str = "log"):
    """Σ weights over lights and pixels (× channels, except for ``lab``): the loss's normaliser
    (≥ 1e-12)."""
    channels = 1 if kind == "lab" else shape[-1]
    return jnp.maximum(jnp.sum(_light_weights(weight, shape[0])) * channels, 1e-12)


def ramp_residuals(params, constraints):
    """The residuals whose sum of squares is :func:`ramp_smoothness` (one vector, possibly
    empty): per ramp leaf its second differences / √(count · (mean square + 1e-12))."""
    out = [jnp.zeros((0,), jnp.float32)]
    c_leaves = jax.tree.leaves(constraints, is_leaf=lambda c: hasattr(c, "forward"))
    for c, x in zip(c_leaves, jax.tree.leaves(params), strict=True):
        if isinstance(c, MonotoneDecreasing | MonotoneIncreasing) and x.shape[0] >= 3:
            d2 = x[2:] - 2 * x[1:-1] + x[:-2]
            out.append((d2 / jnp.sqrt(d2.size * (jnp.mean(x * x) + 1e-12))).reshape(-1))
    return jnp.concatenate(out)


def ramp_smoothness(params, constraints):
    """Σ over ramp leaves of the mean squared second difference along the ramp axis (relative to
    the ramp's mean square, so it is scale-free)."""
    r = ramp_residuals(params, constraints)
    return jnp.sum(r * r)
