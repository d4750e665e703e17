"""Image metrics: how far a real-time trick's render is from the Mitsuba ground truth.

Conventions (stated once, used by every function here):

* Images are NumPy ``[H, W, 3]`` float arrays of linear radiance in linear-sRGB primaries, row 0 at
  the top (as in :mod:`difftrans.imageio`). They must be finite; NaN / inf raise ``ValueError``.
* ``mask`` is ``[H, W]``, either bool or float coverage in ``[0, 1]``; ``None`` means every pixel.
  Pixel *i* counts with weight ``w_i = coverage_i`` (bool -> 0/1), so an anti-aliased silhouette
  pixel contributes in proportion to how much of it is object. Means "over the mask" are
  ``sum(w * v) / sum(w)``; percentiles use the pixels with ``w > 0``. A mask with no coverage
  raises ``ValueError("mask: no object pixels to score ...")``.
* Perceptual metrics (ΔE00, FLIP, SSIM) are computed after ONE fixed display transform shared by
  test and reference: ``x * exposure``, clip to ``[0, 1]``, then (except for ΔE, which works on the
  clipped *linear* values) the sRGB encoding. ``exposure`` defaults to :func:`exposure_from` of the
  *reference*: ``1 / p99`` of the reference's max-channel over the mask, so the test image can never
  move its own exposure. RMSE is computed on the raw linear radiance, without any transform.
* Colour: clipped linear sRGB -> CIE XYZ (IEC 61966-2-1 matrix, white ``Y = 1``, no chromatic
  adaptation) -> CIE L*a*b* relative to the sRGB white D65 (``L* = 100`` for white) -> CIEDE2000
  (Sharma, Wu & Dalal 2005), all through colour-science under its "reference" domain/range scale.
  The standard's 4-decimal matrix puts linear white at ``a*, b* ≈ (0.008, 0.004)``, i.e. ~0.01 ΔE00
  from neutral; that is the standard's own rounding and is left as is.
* FLIP: NVIDIA's LDR-FLIP (``flip_evaluator``), default 67 pixels per degree. LDR-FLIP expects
  **sRGB-encoded** ``[0, 1]`` input (``inputsRGB=True``, its default) and decodes it to linear
  internally; we checked that ``evaluate(srgb(a), srgb(b), "LDR")`` equals
  ``evaluate(a, b, "LDR", inputsRGB=False)`` to ~1e-6, while feeding linear values as if sRGB gives a
  different (wrong) number. So it is given the display-encoded images of :func:`display`.
* ΔE00 below 2.3 counts as not noticeable (the just-noticeable difference, Sharma 2003).
* S-CIELAB (Zhang & Wandell 1996): the exposed, clipped linear image -> XYZ -> opponent space ->
  each opponent channel blurred by the eye's spatial sensitivity at ``ppd`` pixels per degree
  (default 67, as FLIP) -> XYZ -> L*a*b* -> ΔE00. Like FLIP it filters the whole frame and then
  averages with the mask weights. See :func:`scielab_lab` for the published parameters.
* :func:`robust_exposure_from` is a variant of :func:`exposure_from` that one firefly cannot move
  (p99 of the max channel's 3x3 medians over the object); :mod:`difftrans.estimate` uses it.
"""

from __future__ import annotations

import math
import sys
import warnings

import numpy as np

from .errors import FieldError, InputError
from .imageio import srgb_encode

__all__ = ["display", "exposure_from", "linear_srgb_to_lab", "delta_e2000", "delta_e2000_map",
           "jnd_share", "flip_mean", "rmse", "rel_rmse", "ssim", "score", "score_batch",
           "look_score", "noise_floor", "floor_flag", "JND", "SCORE_KEYS",
           "robust_exposure_from", "scielab_kernels", "scielab_lab", "scielab_map", "scielab_mean",
           "SCIELAB_PPD"]

JND = 2.3
"""ΔE00 of a just-noticeable difference."""

SCORE_KEYS = ("delta_e00_mean", "jnd_share", "flip_mean", "rmse", "rel_rmse", "ssim")
"""The keys of a :func:`score` dict, in order."""

_PERCENTILE = 99.0


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------

def _image(name: str, x) -> np.ndarray:
    """``x`` as a finite float64 ``[H, W, 3]`` array, or ValueError naming ``name``."""
    a = np.asarray(x)
    if a.dtype == object or not (np.issubdtype(a.dtype, np.floating)
                                 or np.issubdtype(a.dtype, np.integer)):
        raise FieldError(name, f"expected a float image, got dtype {a.dtype}.")
    if a.ndim != 3 or a.shape[2] != 3:
        raise FieldError(name, f"expected shape [H, W, 3], got {a.shape}.")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise FieldError(name, f"empty image of shape {a.shape}.")
    a = a.astype(np.float64, copy=False)
    bad = ~np.isfinite(a)
    if bad.any():
        raise FieldError(name, f"{int(bad.sum())} non-finite (NaN/inf) values.")
    return a


def _pair(test, ref) -> tuple[np.ndarray, np.ndarray]:
    t = _image("test", test)
    r = _image("ref", ref)
    if t.shape != r.shape:
        raise FieldError("test", f"shape {t.shape} does not match ref shape {r.shape}.")
    return t, r


def _weights(mask, shape: tuple[int, int]) -> np.ndarray:
    """Per-pixel weights ``[H, W]`` float64 in [0, 1] from a bool / coverage mask (None = all)."""
    if mask is None:
        return np.ones(shape, np.float64)
    m = np.asarray(mask)
    if m.shape != tuple(shape):
        raise FieldError("mask", f"expected shape {tuple(shape)}, got {m.shape}.")
    if m.dtype == bool:
        w = m.astype(np.float64)
    else:
        if not (np.issubdtype(m.dtype, np.floating) or np.issubdtype(m.dtype, np.integer)):
            raise FieldError("mask", f"expected bool or float coverage, got dtype {m.dtype}.")
        w = m.astype(np.float64)
        if not np.isfinite(w).all():
            raise FieldError("mask", "non-finite (NaN/inf) coverage values.")
        if w.min() < 0.0 or w.max() > 1.0:
            raise FieldError("mask", f"coverage must lie in [0, 1], got [{w.min():g}, {w.max():g}].")
    if not (w > 0).any():
        raise FieldError("mask", "no object pixels to score (the mask is empty).")
    return w


def _exposure(exposure, ref: np.ndarray, w: np.ndarray) -> float:
    if exposure is None:
        return _exposure_from(ref, w)
    try:
        e = float(exposure)
    except (TypeError, ValueError):
        raise FieldError("exposure", f"expected a positive number, got {exposure!r}.") from None
    if not math.isfinite(e) or e <= 0:
        raise FieldError("exposure", f"expected a finite positive number, got {e!r}.")
    return e


def _exposure_from(ref: np.ndarray, w: np.ndarray) -> float:
    peak = ref.max(axis=-1)[w > 0]
    p = float(np.percentile(peak, _PERCENTILE))
    if not p > 0:
        # a nearly black image (e.g. lit from behind, under 1 % of pixels lit): its brightest pixel
        p = float(peak.max()) if peak.size else 0.0
    if not p > 0:
        raise FieldError("ref", "the reference is all black over the mask (its max-channel radiance is <= 0), so no exposure can be derived from it.")
    return 1.0 / p


def _wmean(v: np.ndarray, w: np.ndarray) -> float:
    return float(np.sum(v * w) / np.sum(w))


def _prepare(test, ref, mask, exposure):
    t, r = _pair(test, ref)
    w = _weights(mask, r.shape[:2])
    return t, r, w, _exposure(exposure, r, w)


# ---------------------------------------------------------------------------------------------
# Display transform and colour
# ---------------------------------------------------------------------------------------------

def exposure_from(reference: np.ndarray, mask: np.ndarray | None = None) -> float:
    """The fixed exposure for scoring against ``reference``.

    Args:
        reference: ``[H, W, 3]`` linear radiance (the ground truth).
        mask: ``[H, W]`` bool / coverage, or None for all pixels.

    Returns:
        ``1 / p99`` (unitless scale, 1 / radiance), p99 being the 99th percentile of the
        max-channel radiance over the pixels with coverage > 0.

    Raises:
        ValueError: empty mask, or a reference that is all black over it.
    """
    r = _image("ref", reference)
    return _exposure_from(r, _weights(mask, r.shape[:2]))


def display(image: np.ndarray, exposure: float) -> np.ndarray:
    """Linear radiance -> display image: ``srgb_encode(clip(image * exposure, 0, 1))``.

    Args:
        image: ``[H, W, 3]`` linear radiance.
        exposure: scale applied before clipping (1 / radiance), > 0.

    Returns:
        ``[H, W, 3]`` float32, sRGB-encoded, in ``[0, 1]``.
    """
    x = _image("image", image)
    e = _exposure(exposure, x, np.ones(x.shape[:2]))
    return np.ascontiguousarray(srgb_encode(x * e), dtype=np.float32)


def _linear_display(x: np.ndarray, exposure: float) -> np.ndarray:
    return np.clip(x * exposure, 0.0, 1.0)


def linear_srgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """Linear sRGB (white = 1) -> CIE L*a*b* (D65 white).

    Args:
        rgb: ``[..., 3]`` linear sRGB, not encoded; normally in ``[0, 1]`` (values are not clipped
            here).

    Returns:
        ``[..., 3]`` float64 L*a*b*: L* in ``[0, 100]`` for rgb in ``[0, 1]``; a*, b* unbounded.
    """
    import colour

    cs = colour.RGB_COLOURSPACES["sRGB"]
    with colour.domain_range_scale("reference"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        xyz = colour.RGB_to_XYZ(np.asarray(rgb, np.float64), cs, apply_cctf_decoding=False)
        return np.asarray(colour.XYZ_to_Lab(xyz, cs.whitepoint), np.float64)


def delta_e2000(lab1: np.ndarray, lab2: np.ndarray) -> np.ndarray:
    """CIEDE2000 colour difference (kL = kC = kH = 1) between L*a*b* colours.

    Args:
        lab1, lab2: ``[..., 3]`` CIE L*a*b* (L* in [0, 100]), broadcastable.

    Returns:
        ``[...]`` float64 ΔE00 (unitless; ~2.3 is just noticeable).
    """
    import colour

    with colour.domain_range_scale("reference"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(colour.delta_E(np.asarray(lab1, np.float64),
                                         np.asarray(lab2, np.float64), method="CIE 2000"),
                          np.float64)


def _de_map(t, r, w, e) -> np.ndarray:
    de = delta_e2000(linear_srgb_to_lab(_linear_display(t, e)),
                     linear_srgb_to_lab(_linear_display(r, e)))
    return np.where(w > 0, de, np.nan)


def delta_e2000_map(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None,
                    exposure: float | None = None) -> np.ndarray:
    """Per-pixel CIEDE2000 between the exposed, clipped images.

    Args:
        test, ref: ``[H, W, 3]`` linear radiance.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure (1 / radiance); None = :func:`exposure_from` ``(ref, mask)``.

    Returns:
        ``[H, W]`` float64 ΔE00; NaN outside the mask (coverage 0).
    """
    return _de_map(*_prepare(test, ref, mask, exposure))


def jnd_share(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None,
              exposure: float | None = None, threshold: float = JND) -> float:
    """Coverage-weighted share of object pixels whose ΔE00 is below ``threshold``.

    Args:
        test, ref: ``[H, W, 3]`` linear radiance.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = from the reference.
        threshold: ΔE00 below which a difference is invisible (default 2.3, one JND).

    Returns:
        Share in ``[0, 1]`` (1 = every pixel indistinguishable).
    """
    t, r, w, e = _prepare(test, ref, mask, exposure)
    de = _de_map(t, r, w, e)
    return _wmean(np.where(w > 0, de < threshold, False).astype(np.float64), w)


# ---------------------------------------------------------------------------------------------
# FLIP, RMSE, SSIM
# ---------------------------------------------------------------------------------------------

def _flip_map(ref_disp: np.ndarray, test_disp: np.ndarray) -> np.ndarray:
    """LDR-FLIP error map ``[H, W]`` of two sRGB-encoded [0, 1] float32 images.

    flip_evaluator prints and calls ``sys.exit`` (or raises a bare TypeError) on bad input, so
    everything it could reject is checked here first.
    """
    import flip_evaluator

    for name, a in (("ref", ref_disp), ("test", test_disp)):
        if a.dtype != np.float32 or a.ndim != 3 or a.shape[2] != 3:
            raise FieldError(name, f"FLIP needs [H, W, 3] float32, got {a.shape} {a.dtype}.")
        if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
            raise FieldError(name, "FLIP LDR needs finite values in [0, 1].")
    if ref_disp.shape != test_disp.shape:
        raise FieldError("test", f"shape {test_disp.shape} does not match ref {ref_disp.shape}.")
    try:
        err, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(ref_disp),
                                            np.ascontiguousarray(test_disp), "LDR",
                                            applyMagma=False)
    except SystemExit as ex:  # pragma: no cover - guarded above
        raise RuntimeError(f"flip_evaluator exited ({ex.code}); see its message above.") from ex
    finally:
        sys.stdout.flush()
    return np.asarray(err, np.float64).reshape(ref_disp.shape[:2])


def flip_mean(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None,
              exposure: float | None = None) -> float:
    """Mean LDR-FLIP error over the mask, on the display-encoded images.

    The FLIP map is computed on the whole frame (its filters see the background around the
    object, as a viewer would) and then averaged with the mask weights.

    Args:
        test, ref: ``[H, W, 3]`` linear radiance.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = from the reference.

    Returns:
        Mean FLIP in ``[0, 1]`` (0 = identical).
    """
    t, r, w, e = _prepare(test, ref, mask, exposure)
    err = _flip_map(display(r, e), display(t, e))
    return _wmean(err, w)


def rmse(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Root-mean-square error in linear radiance over the mask (all three channels).

    Args:
        test, ref: ``[H, W, 3]`` linear radiance.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.

    Returns:
        ``sqrt(sum_i w_i mean_c (t - r)^2 / sum_i w_i)``, in radiance units.
    """
    t, r = _pair(test, ref)
    w = _weights(mask, r.shape[:2])
    return math.sqrt(_wmean(np.mean((t - r) ** 2, axis=-1), w))


def rel_rmse(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None) -> float:
    """RMSE relative to the reference's RMS radiance over the mask.

    Args:
        test, ref: ``[H, W, 3]`` linear radiance.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.

    Returns:
        ``rmse(test, ref) / sqrt(sum_i w_i mean_c r^2 / sum_i w_i)`` (unitless; 0 = identical).

    Raises:
        ValueError: the reference is all black over the mask.
    """
    t, r = _pair(test, ref)
    w = _weights(mask, r.shape[:2])
    return _rel_rmse(t, r, w)


def _rel_rmse(t, r, w) -> float:
    norm = math.sqrt(_wmean(np.mean(r ** 2, axis=-1), w))
    if not norm > 0:
        raise FieldError("ref", "the reference is all black over the mask; relative RMSE is "
                         "undefined.")
    return math.sqrt(_wmean(np.mean((t - r) ** 2, axis=-1), w)) / norm


def _ssim_win(h: int, w: int) -> int:
    side = min(h, w)
    if side < 3:
        raise FieldError("image", f"SSIM needs at least 3 pixels per side, got {h}x{w}.")
    return min(7, side if side % 2 else side - 1)


def ssim(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None,
         exposure: float | None = None) -> float:
    """Mean SSIM over the mask, on the display-encoded images.

    scikit-image's ``structural_similarity`` (uniform 7x7 window, or the largest odd window that
    fits a smaller image, ``data_range=1``), its full SSIM map averaged over the channels and then
    with the mask weights.

    Args:
        test, ref: ``[H, W, 3]`` linear radiance, at least 3x3 pixels.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = from the reference.

    Returns:
        Mean SSIM in ``[-1, 1]`` (1 = identical).
    """
    t, r, w, e = _prepare(test, ref, mask, exposure)
    return _ssim(display(t, e), display(r, e), w)


def _ssim(td: np.ndarray, rd: np.ndarray, w: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    _, smap = structural_similarity(rd.astype(np.float64), td.astype(np.float64),
                                    channel_axis=-1, data_range=1.0, full=True,
                                    win_size=_ssim_win(*rd.shape[:2]))
    return _wmean(np.mean(smap, axis=-1), w)


# ---------------------------------------------------------------------------------------------
# Scores
# ---------------------------------------------------------------------------------------------

def score(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None,
          exposure: float | None = None) -> dict[str, float]:
    """All metrics of ``test`` against ``ref`` under one shared display transform.

    Args:
        test, ref: ``[H, W, 3]`` linear radiance (ref = ground truth).
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = :func:`exposure_from` ``(ref, mask)``.

    Returns:
        ``{"delta_e00_mean", "jnd_share", "flip_mean", "rmse", "rel_rmse", "ssim"}`` as floats
        (ΔE00, share in [0, 1], FLIP in [0, 1], radiance, unitless, SSIM in [-1, 1]).

    Raises:
        ValueError: bad shapes, non-finite values, empty mask, all-black reference, bad exposure.
    """
    t, r, w, e = _prepare(test, ref, mask, exposure)
    rel = _rel_rmse(t, r, w)  # raises first on an all-black reference, even with an exposure
    de = _de_map(t, r, w, e)
    de0 = np.where(w > 0, de, 0.0)
    td, rd = display(t, e), display(r, e)
    return {
        "delta_e00_mean": _wmean(de0, w),
        "jnd_share": _wmean(np.where(w > 0, de < JND, False).astype(np.float64), w),
        "flip_mean": _wmean(_flip_map(rd, td), w),
        "rmse": math.sqrt(_wmean(np.mean((t - r) ** 2, axis=-1), w)),
        "rel_rmse": rel,
        "ssim": _ssim(td, rd, w),
    }


def score_batch(tests: np.ndarray, refs: np.ndarray, mask: np.ndarray | None = None,
                exposures=None) -> tuple[list[dict[str, float]], dict[str, float]]:
    """:func:`score` for each of L lights, and the mean over the lights.

    Args:
        tests, refs: ``[L, H, W, 3]`` linear radiance, one image per light.
        mask: ``[H, W]`` (shared) or ``[L, H, W]`` bool / coverage, or None for all pixels.
        exposures: None (each light's exposure from its own reference), one number for all, or a
            length-L sequence.

    Returns:
        ``(per_light, mean)``: a list of L score dicts, and a dict with the same keys holding the
        unweighted mean over the lights.
    """
    T, R = np.asarray(tests), np.asarray(refs)
    if T.ndim != 4 or R.ndim != 4:
        raise FieldError("tests", f"expected [L, H, W, 3] stacks, got {T.shape} and {R.shape}.")
    if T.shape != R.shape:
        raise FieldError("tests", f"shape {T.shape} does not match refs shape {R.shape}.")
    n = T.shape[0]
    if n == 0:
        raise FieldError("tests", "no lights to score (L = 0).")
    if mask is not None and np.ndim(mask) == 3:
        if np.shape(mask)[0] != n:
            raise FieldError("mask", f"expected {n} per-light masks, got shape {np.shape(mask)}.")
        masks = list(mask)
    else:
        masks = [mask] * n
    if exposures is None or np.ndim(exposures) == 0:
        exps = [exposures] * n
    else:
        exps = list(exposures)
        if len(exps) != n:
            raise FieldError("exposures", f"expected {n} values, got {len(exps)}.")
    per = []
    for i in range(n):
        try:
            per.append(score(T[i], R[i], masks[i], exps[i]))
        except ValueError as ex:  # an input problem stays one, a bug stays a plain ValueError
            cls = InputError if isinstance(ex, InputError) else ValueError
            raise cls(f"light {i}: {ex}") from ex
    mean = {k: float(np.mean([s[k] for s in per])) for k in SCORE_KEYS}
    return per, mean


def look_score(e_model: float, e_lambert: float, eps: float = 1e-6) -> float:
    """Share of the best-fit Lambert error a model removes: ``1 - E(model) / E(Lambert)``.

    E is the mean ΔE00 against the ground truth. 1 = perfect model, 0 = no better than Lambert
    (exactly 0 for the Lambert fit itself), negative = worse than Lambert.

    Args:
        e_model: mean ΔE00 of the model, >= 0.
        e_lambert: mean ΔE00 of the best-fit Lambert baseline on the same views, >= 0.
        eps: ΔE00 at or below which the Lambert error counts as zero.

    Returns:
        The look score (unitless), or NaN when ``e_lambert <= eps``: Lambert already matches the
        ground truth, so there is no translucency look to recover and the ratio is meaningless.
    """
    em, el = float(e_model), float(e_lambert)
    for name, v in (("e_model", em), ("e_lambert", el)):
        if not math.isfinite(v) or v < 0:
            raise FieldError(name, f"expected a finite mean ΔE00 >= 0, got {v!r}.")
    if el <= eps:
        return float("nan")
    return 1.0 - em / el


def noise_floor(render_a: np.ndarray, render_b: np.ndarray, mask: np.ndarray | None = None,
                exposure: float | None = None) -> dict[str, float]:
    """The metrics between two ground-truth renders that differ only in the random seed.

    No model can be told apart from the truth by less than this. It is :func:`score` with
    ``render_b`` as the reference (and the exposure taken from ``render_b``).

    Args:
        render_a, render_b: ``[H, W, 3]`` linear radiance, same scene and spp, different seeds.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = from ``render_b``.

    Returns:
        A :func:`score` dict (all errors 0, SSIM and JND share 1, for identical renders).
    """
    return score(render_a, render_b, mask, exposure)


def floor_flag(floor_de: float, lambert_de: float, factor: float = 0.25) -> bool:
    """True when the ground truth's own noise is too large to judge models against it.

    Args:
        floor_de: mean ΔE00 of the noise floor (:func:`noise_floor`).
        lambert_de: mean ΔE00 of the best-fit Lambert baseline.
        factor: share of the Lambert error the floor may reach (default a quarter).

    Returns:
        ``floor_de > factor * lambert_de``.
    """
    f, l = float(floor_de), float(lambert_de)
    for name, v in (("floor_de", f), ("lambert_de", l)):
        if not math.isfinite(v) or v < 0:
            raise FieldError(name, f"expected a finite mean ΔE00 >= 0, got {v!r}.")
    return bool(f > factor * l)


# ---------------------------------------------------------------------------------------------
# Robust exposure
# ---------------------------------------------------------------------------------------------

def robust_exposure_from(reference: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Like :func:`exposure_from`, but from a statistic that one firefly cannot move.

    Each object pixel's max-channel radiance is replaced by the median over the object pixels
    (coverage > 0) of its 3x3 window, for the pixels whose window holds at least 3 of them; the
    99th percentile of those medians maps to 1. A single outlier is one of >= 3 values of every
    window it falls in, so it is never a median: it only moves the windows around it to a
    neighbouring order statistic, nothing on a smooth image. (On a small object, hundreds of
    pixels, the p99 of :func:`exposure_from` interpolates towards the maximum, so one firefly moves
    it.) The background never enters a window, so a bright silhouette (rim or back light) keeps its
    brightness.

    Args:
        reference: ``[H, W, 3]`` linear radiance (the ground truth).
        mask: ``[H, W]`` bool / coverage, or None for all pixels.

    Returns:
        ``1 / p`` (1 / radiance). With no pixel having 3 object pixels in its window (a scatter of
        isolated pixels) all object pixels are used; if the medians are black over the whole mask
        it falls back to their maximum, then to :func:`exposure_from`.

    Raises:
        ValueError: empty mask, or a reference that is all black over it.
    """
    r = _image("ref", reference)
    w = _weights(mask, r.shape[:2])
    inside = w > 0
    peak = np.where(inside, r.max(axis=-1), np.nan)
    win = np.lib.stride_tricks.sliding_window_view(np.pad(peak, 1, constant_values=np.nan), (3, 3))
    win = np.sort(win.reshape(*peak.shape, 9), axis=-1)          # NaN (outside) sorts last
    n = np.sum(np.isfinite(win), axis=-1)
    lo = np.take_along_axis(win, np.maximum(n - 1, 0)[..., None] // 2, -1)[..., 0]
    hi = np.take_along_axis(win, (n // 2)[..., None], -1)[..., 0]
    med = (lo + hi) / 2.0
    use = inside & (n >= 3)
    vals = med[use] if use.any() else med[inside]
    p = float(np.percentile(vals, _PERCENTILE))
    if not p > 0:
        p = float(vals.max())
    if not p > 0:
        return _exposure_from(r, w)
    return 1.0 / p


# ---------------------------------------------------------------------------------------------
# S-CIELAB
# ---------------------------------------------------------------------------------------------

SCIELAB_PPD = 67.0
"""Default pixels per degree of visual angle for S-CIELAB (FLIP's default: a 0.7 m wide 3840-pixel
monitor seen from 0.7 m)."""

# XYZ (CIE 1931 2°) -> the Poirson & Wandell (1993) opponent space (luminance, red-green,
# blue-yellow), from cmatrix.m ('xyz2opp', spacetype 2) of the authors' S-CIELAB code.
_XYZ_TO_OPP = np.array([[278.7336, 721.8031, -106.5520],
                        [-448.7736, 289.8056, 77.1569],
                        [85.9513, -589.9859, 501.1089]]) / 1000.0
_OPP_TO_XYZ = np.linalg.inv(_XYZ_TO_OPP)
# (full width at half maximum in degrees, weight) of each Gaussian, per opponent channel, from
# separableFilters.m of the same code (its weights normalised to sum to 1 per channel).
_SCIELAB_FILTERS = (((0.05, 1.00327), (0.225, 0.114416), (7.0, -0.117686)),
                    ((0.0685, 0.616725), (0.826, 0.383275)),
                    ((0.0920, 0.567885), (0.6451, 0.432115)))


def _ppd(ppd) -> float:
    try:
        v = float(ppd)
    except (TypeError, ValueError):
        raise FieldError("ppd", f"expected pixels per degree (a positive number), "
                         f"got {ppd!r}.") from None
    if not math.isfinite(v) or v <= 0:
        raise FieldError("ppd", f"expected a finite positive number of pixels per degree, got {v!r} "
                         f"(the default {SCIELAB_PPD:g} is a 4K monitor at arm's length).")
    return v


def _scielab_taps(ppd: float) -> list[list[tuple[float, np.ndarray]]]:
    """Per opponent channel, ``(weight, 1-D taps)`` of each Gaussian: pixel-integrated, summing to 1
    over a support of one degree (odd width ``2 * ceil(ppd / 2) - 1``, as separableFilters.m)."""
    from scipy.special import erf

    width = max(1, 2 * math.ceil(ppd / 2) - 1)
    x = np.arange(width) - width // 2
    out = []
    for channel in _SCIELAB_FILTERS:
        comps = []
        for fwhm_deg, weight in channel:
            s = fwhm_deg * ppd / (2.0 * math.sqrt(2.0 * math.log(2.0))) * math.sqrt(2.0)
            g = erf((x + 0.5) / s) - erf((x - 0.5) / s)
            comps.append((weight, g / g.sum()))
        out.append(comps)
    return out


def scielab_kernels(ppd: float = SCIELAB_PPD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three 2-D S-CIELAB point spreads (luminance, red-green, blue-yellow) at ``ppd``.

    Args:
        ppd: pixels per degree of visual angle, > 0.

    Returns:
        Three ``[K, K]`` float64 kernels, ``K = 2 * ceil(ppd / 2) - 1``; each sums to 1 (its weights
        do), so a uniform image is unchanged by filtering. See :func:`scielab_lab`.
    """
    return tuple(sum(wt * np.outer(g, g) for wt, g in ch) for ch in _scielab_taps(_ppd(ppd)))


def scielab_lab(rgb: np.ndarray, ppd: float = SCIELAB_PPD) -> np.ndarray:
    """S-CIELAB's spatially filtered L*a*b* of a linear sRGB image (Zhang & Wandell 1996).

    X. Zhang and B. A. Wandell, "A spatial extension of CIELAB for digital color image
    reproduction", SID Symposium Digest 27 (1996) 731-734 (journal version J. SID 5(1) 61-63,
    1997). Linear sRGB -> XYZ (as :func:`linear_srgb_to_lab`) -> opponent space O1 (luminance),
    O2 (red-green), O3 (blue-yellow) with the Poirson & Wandell (1993) matrix -> each channel
    convolved with a weighted sum of Gaussians, the eye's spatial sensitivity -> XYZ -> L*a*b*
    (D65 white). Parameters, from the authors' released code (cmatrix.m, separableFilters.m),
    full widths at half maximum in degrees and weights (summing to 1 per channel):

    ==============  ===================================  ==============================
    channel         FWHM (deg)                           weights
    ==============  ===================================  ==============================
    O1 luminance    0.05, 0.225, 7.0                     1.00327, 0.114416, -0.117686
    O2 red-green    0.0685, 0.826                        0.616725, 0.383275
    O3 blue-yellow  0.0920, 0.6451                       0.567885, 0.432115
    ==============  ===================================  ==============================

    (The paper's table gives the same Gaussians as spreads s of ``exp(-r² / s²)``, s = FWHM / 1.665,
    e.g. 0.0283, 0.133, 4.336 deg for luminance, with unnormalised weights.) As in the authors'
    code each Gaussian is cut to one degree of support and renormalised (so the 7° component acts
    as a local mean over 1°); unlike it, each tap integrates the Gaussian over its pixel (the code
    upsamples to 224 ppd for the same purpose), so a Gaussian narrower than a pixel is the identity.
    Each 2-D Gaussian is applied separably, rows then columns, with the frame mirrored at its edges.

    Args:
        rgb: ``[H, W, 3]`` linear sRGB, normally the exposed, clipped display values in [0, 1].
        ppd: pixels per degree of visual angle, > 0.

    Returns:
        ``[H, W, 3]`` float64 L*a*b* of the filtered image.
    """
    import colour
    from scipy.ndimage import convolve1d

    x = _image("rgb", rgb)
    taps = _scielab_taps(_ppd(ppd))
    cs = colour.RGB_COLOURSPACES["sRGB"]
    with colour.domain_range_scale("reference"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        xyz = np.asarray(colour.RGB_to_XYZ(x, cs, apply_cctf_decoding=False), np.float64)
        opp = xyz @ _XYZ_TO_OPP.T
        out = np.zeros_like(opp)
        for c, comps in enumerate(taps):
            for wt, g in comps:
                out[..., c] += wt * convolve1d(convolve1d(opp[..., c], g, axis=0, mode="reflect"),
                                               g, axis=1, mode="reflect")
        return np.asarray(colour.XYZ_to_Lab(out @ _OPP_TO_XYZ.T, cs.whitepoint), np.float64)


def scielab_map(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None,
                exposure: float | None = None, ppd: float = SCIELAB_PPD) -> np.ndarray:
    """Per-pixel S-CIELAB error: CIEDE2000 between the :func:`scielab_lab` of both images.

    Both images get the same display transform (exposure, clip to [0, 1], linear) and are filtered
    over the whole frame; ΔE00 (not the original paper's ΔE*ab) on the filtered L*a*b*.

    Args:
        test, ref: ``[H, W, 3]`` linear radiance.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = :func:`exposure_from` ``(ref, mask)``.
        ppd: pixels per degree of visual angle (default 67).

    Returns:
        ``[H, W]`` float64 ΔE00 of the filtered images; NaN outside the mask.
    """
    t, r, w, e = _prepare(test, ref, mask, exposure)
    p = _ppd(ppd)
    de = delta_e2000(scielab_lab(_linear_display(t, e), p), scielab_lab(_linear_display(r, e), p))
    return np.where(w > 0, de, np.nan)


def scielab_mean(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None,
                 exposure: float | None = None, ppd: float = SCIELAB_PPD) -> float:
    """Mean S-CIELAB ΔE00 over the mask (:func:`scielab_map` averaged with the mask weights).

    Args:
        test, ref: ``[H, W, 3]`` linear radiance.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = from the reference.
        ppd: pixels per degree of visual angle (default 67).

    Returns:
        Mean ΔE00 of the filtered images (0 = identical).
    """
    t, r, w, e = _prepare(test, ref, mask, exposure)
    return _wmean(np.nan_to_num(scielab_map(t, r, w, e, ppd)), w)
