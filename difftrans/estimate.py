"""Scoring against a noisy Monte Carlo reference: debiased errors from two independent renders,
tile x light bootstrap intervals, paired model selection, score ceilings, and the spp an interval
needs. Pure NumPy; every function is pure (randomness only from the Generator or seed passed in).

Conventions (stated once, used by every function here; image conventions as :mod:`.metrics`):

* Images are ``[H, W, 3]`` finite float arrays of linear radiance. ``model`` is a trick's render;
  ``ref1`` and ``ref2`` are two ground-truth renders of the same scene and light at the same spp
  with different seeds (independent noise). ``(ref1 + ref2) / 2`` is the *combined* reference, the
  one plain metrics (ΔE00, JND share, S-CIELAB) are computed against.
* ``mask`` is ``[H, W]`` bool or coverage in [0, 1] (None = every pixel): pixel *i* has weight
  ``w_i``; a mean is ``Σ w v / Σ w``. Per-pixel maps are NaN where ``w = 0``.
* Exposure: one per light, :func:`.metrics.robust_exposure_from` of the *combined* reference,
  shared by the model and both references (no image can move it, one firefly cannot either).
  CIELAB quantities use the display convention of :mod:`.metrics` (``x * exposure``, clipped to
  [0, 1], linear); linear-RGB quantities use the raw radiance, like :func:`.metrics.rmse`.
* Debiased error. Per pixel ``d_i = <f(m) - f(r1), f(m) - f(r2)>``; ``D = Σ w d / Σ w`` (signed:
  noise can make it negative) and the error is ``sqrt(max(D, 0))``. Because r1 and r2 are
  independent, ``E[D] = mean |f(m) - E f(r)|²`` exactly: unbiased for the squared error against
  the true image when f is linear. Spaces:

  - ``"lab"``: f = CIE L*a*b* of the exposed, clipped image, ``<,>`` the sum over L*, a*, b*.
    D is in ΔE*ab² and the error is a debiased **RMS ΔE*ab** (CIE 1976 distance; an RMS, not a
    mean, and not ΔE00, which is not a Euclidean distance, so it has no product form).
  - ``"rgb"``: f = identity on raw radiance, ``<,>`` the mean over the channels: a debiased RMSE.
  - ``"scielab"``: f = :func:`.metrics.scielab_lab` of the exposed, clipped image (whole frame
    filtered first), ``<,>`` as "lab": a debiased RMS S-CIELAB ΔE*ab.

  For nonlinear f, ``E f(r) = f(t) + b`` with ``b ≈ ½ Σ H_f σ²`` (second order in the noise). For
  L* = 116 Y^(1/3) - 16: ``b_L ≈ -(116/9) Y^(1/3) (σ_Y/Y)²``, i.e. -0.08 ΔE at 10 % relative
  pixel noise and Y = 0.2, -0.7 at 30 %; a*, b* alike. Then ``E[D] = |e - b|² = |e|² - 2 e·b +
  |b|²`` (e = f(m) - f(t)), so √D is off by at most about ``|b|`` ΔE. Near the clip level
  (exposed radiance ≈ 1, by construction ~1 % of pixels) clipping makes b first order (≈ -0.4 σ
  at the clip point). Plain errors against the combined reference are biased by the whole noise
  variance instead: ``E|f(m) - f(r̄)|² ≈ |e|² + tr Σ / 2``.
* Tiles: each image is cut into ``tile x tile`` squares from the top-left (edge tiles smaller;
  default 8 px: ~50 tiles on a 64² object, a few hundred at 128²). Per (light, tile) a
  :class:`TileSums` keeps ``Σ w v`` and ``Σ w``; tiles with no weight under any light are
  dropped. Models scored with the same mask and tile size have the same tiles: pairing needs that.
* Bootstrap (:func:`draw_resamples`): B resamples (default 2000) from a fixed
  ``numpy.random.Generator`` (or an int seed, default 0). Each draws T tiles with replacement,
  **the same draw for every light** (a tile is one region of the surface seen under every light;
  this keeps the correlation between lights) while the lights stay the fixed set rendered: the
  interval is for these lights, with reference noise and the spread over the surface as its
  uncertainty. With ``resample_lights=True`` the L lights are also drawn with replacement,
  independently of the tiles, within each group when groups are given (Owen 2007, "the pigeonhole
  bootstrap", for a crossed tiles x lights design): it targets a population of light directions
  and is conservative (about 3x the variance when pixel noise dominates); use it with 8+ lights.
  A resample's statistic is ``Σ c (Σ w v) / Σ c (Σ w)`` over its draw counts c (then
  ``sqrt(max(., 0))`` for debiased sums: ``root=True``). Intervals are percentile intervals at
  ``level`` (default 0.9: the 5 % and 95 % quantiles), so ``high`` is a one-sided
  ``(1 + level) / 2`` upper bound. Everything computed from one :class:`Resamples` is paired.
* Groups: a length-L sequence of labels, one per light (e.g. "front", "side", "back", "grazing").
* Units: errors in the units of their space (ΔE*ab, radiance, ΔE00 for plain sums); look scores and
  shares unitless.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import metrics as M
from .errors import FieldError

__all__ = ["combined_exposure", "debiased_map", "debiased_error", "null_map", "score_maps",
           "reference_colours", "ReferenceColours",
           "reference_maps", "tile_sums", "draw_resamples", "error_intervals", "look_intervals",
           "select_paired", "plain_ceiling", "debiased_ceiling", "spp_for_half_width",
           "Debiased", "TileSums", "Resamples", "Interval", "Intervals", "Selection", "Ceiling",
           "SPACES", "TILE", "B", "LEVEL", "MARGIN", "TARGET_HALF_WIDTH"]

SPACES = ("lab", "rgb", "scielab")
TILE = 8
"""Default tile side, pixels."""
B = 2000
"""Default number of bootstrap resamples (Monte Carlo error of a 5 % / 95 % quantile: ±0.5 % in
probability)."""
LEVEL = 0.9
"""Default two-sided interval level."""
MARGIN = 0.5
"""Default practical margin of :func:`select_paired`, debiased ΔE*ab."""
TARGET_HALF_WIDTH = 0.02
"""Default target half-width of the look score's interval (:func:`spp_for_half_width`)."""


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Debiased:
    """A debiased error: ``d`` the signed mean product D, ``error`` = ``sqrt(max(d, 0))``."""
    d: float
    error: float


@dataclass(frozen=True)
class TileSums:
    """Per (light, tile) sums of one per-pixel quantity: ``wv`` = Σ w v and ``w`` = Σ w, both
    ``[L, T]``; ``origins`` ``[T, 2]`` the (row, col) of each kept tile's top-left pixel."""
    wv: np.ndarray
    w: np.ndarray
    origins: np.ndarray
    tile: int

    @property
    def n_lights(self) -> int:
        return self.wv.shape[0]

    @property
    def n_tiles(self) -> int:
        return self.wv.shape[1]

    def mean(self) -> float:
        """The pooled mean over every light and tile, ``Σ wv / Σ w``."""
        return float(self.wv.sum() / self.w.sum())


@dataclass(frozen=True)
class Resamples:
    """Bootstrap draw counts: ``tiles`` ``[B, T]`` (shared by all lights), ``lights`` ``[B, L]``
    (all ones when the lights are held fixed)."""
    tiles: np.ndarray
    lights: np.ndarray


@dataclass(frozen=True)
class Interval:
    """A point estimate and its percentile bootstrap interval ``[low, high]`` at ``level``."""
    estimate: float
    low: float
    high: float
    level: float

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2.0


@dataclass(frozen=True)
class Intervals:
    """Overall, per light (in light order) and per group (label -> interval)."""
    overall: Interval
    per_light: tuple[Interval, ...]
    per_group: dict[str, Interval]


@dataclass(frozen=True)
class Selection:
    """:func:`select_paired`'s answer: ``choice`` the chosen candidate, ``best`` the one with the
    lowest point estimate, each candidate's ``errors`` and ``diffs`` (E_k - E_best; ``high`` is the
    upper bound compared with ``margin``), all with intervals."""
    choice: int
    best: int
    errors: tuple[Interval, ...]
    diffs: tuple[Interval, ...]
    margin: float


@dataclass(frozen=True)
class Ceiling:
    """The look score a perfect model gets against this reference: ``value``; ``perfect_error``
    the error it is charged; ``below`` True where ``value`` < the threshold (0.9)."""
    value: float
    perfect_error: float
    below: bool


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------

def _space(space: str) -> str:
    if space not in SPACES:
        raise FieldError("space", f"expected one of {', '.join(map(repr, SPACES))}, got {space!r}.")
    return space


def _refs(ref1, ref2, model=None):
    r1, r2 = M._image("ref1", ref1), M._image("ref2", ref2)
    if r2.shape != r1.shape:
        raise FieldError("ref2", f"shape {r2.shape} does not match ref1 shape {r1.shape}; render "
                         "both references at the same resolution.")
    if model is None:
        return r1, r2
    m = M._image("model", model)
    if m.shape != r1.shape:
        raise FieldError("model", f"shape {m.shape} does not match the references' {r1.shape}; "
                         "render the model at the reference resolution.")
    return m, r1, r2


def _exposure(exposure, r1, r2, w) -> float:
    if exposure is None:
        return M.robust_exposure_from((r1 + r2) / 2.0, w)
    return M._exposure(exposure, r1, w)


def _level(level) -> float:
    try:
        v = float(level)
    except (TypeError, ValueError):
        v = math.nan
    if not 0.0 < v < 1.0:
        raise FieldError("level", f"expected an interval level in (0, 1), e.g. 0.9, got {level!r}.")
    return v


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise FieldError("rng", f"expected a numpy.random.Generator or an int seed, got {rng!r}.")


def _positive(name: str, v, hint: str = "") -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise FieldError(name, f"expected a positive number, got {v!r}.{hint}") from None
    if not math.isfinite(x) or x <= 0:
        raise FieldError(name, f"expected a finite positive number, got {v!r}.{hint}")
    return x


def _same_tiles(name: str, a: TileSums, b: TileSums) -> None:
    if a.w.shape != b.w.shape or not np.array_equal(a.origins, b.origins) \
            or not np.allclose(a.w, b.w, rtol=1e-9, atol=1e-12):
        raise FieldError(name, "its tiles or weights differ from the first one's; tile every "
                         "quantity with the same mask and tile size so they can be paired.")


# ---------------------------------------------------------------------------------------------
# Per-pixel maps
# ---------------------------------------------------------------------------------------------

def combined_exposure(ref1: np.ndarray, ref2: np.ndarray, mask: np.ndarray | None = None) -> float:
    """The shared exposure: :func:`.metrics.robust_exposure_from` of ``(ref1 + ref2) / 2``.

    Args:
        ref1, ref2: ``[H, W, 3]`` linear radiance, two independent renders.
        mask: ``[H, W]`` bool / coverage, or None.

    Returns:
        Exposure (1 / radiance).
    """
    r1, r2 = _refs(ref1, ref2)
    return _exposure(None, r1, r2, M._weights(mask, r1.shape[:2]))


def _f(x: np.ndarray, space: str, e: float, ppd: float) -> np.ndarray:
    if space == "rgb":
        return x
    disp = M._linear_display(x, e)
    return M.linear_srgb_to_lab(disp) if space == "lab" else M.scielab_lab(disp, ppd)


def _dot(a: np.ndarray, b: np.ndarray, space: str) -> np.ndarray:
    return np.mean(a * b, axis=-1) if space == "rgb" else np.sum(a * b, axis=-1)


def _prepare(model, ref1, ref2, mask, exposure, space, ppd):
    m, r1, r2 = _refs(ref1, ref2, model)
    w = M._weights(mask, r1.shape[:2])
    space = _space(space)
    p = M._ppd(ppd)
    e = 1.0 if space == "rgb" else _exposure(exposure, r1, r2, w)
    return m, r1, r2, w, e, space, p


def debiased_map(model: np.ndarray, ref1: np.ndarray, ref2: np.ndarray,
                 mask: np.ndarray | None = None, exposure: float | None = None,
                 space: str = "lab", ppd: float = M.SCIELAB_PPD) -> np.ndarray:
    """Per-pixel products ``d_i = <f(m) - f(r1), f(m) - f(r2)>`` (see the module docstring).

    Args:
        model: ``[H, W, 3]`` linear radiance of the model.
        ref1, ref2: ``[H, W, 3]`` two independent ground-truth renders.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = :func:`combined_exposure` (unused for "rgb").
        space: "lab" (ΔE*ab²), "rgb" (radiance², mean over channels) or "scielab" (ΔE*ab²).
        ppd: pixels per degree for "scielab".

    Returns:
        ``[H, W]`` float64 signed products (mean over many pixels ≈ the squared error against the
        true image); NaN outside the mask.
    """
    m, r1, r2, w, e, space, p = _prepare(model, ref1, ref2, mask, exposure, space, ppd)
    fm = _f(m, space, e, p)
    d = _dot(fm - _f(r1, space, e, p), fm - _f(r2, space, e, p), space)
    return np.where(w > 0, d, np.nan)


def debiased_error(model: np.ndarray, ref1: np.ndarray, ref2: np.ndarray,
                   mask: np.ndarray | None = None, exposure: float | None = None,
                   space: str = "lab", ppd: float = M.SCIELAB_PPD) -> Debiased:
    """The debiased error of ``model`` over the mask: D and ``sqrt(max(D, 0))``.

    Args: as :func:`debiased_map`.

    Returns:
        :class:`Debiased` (``d`` in the space's squared units, ``error`` in its units: RMS ΔE*ab
        for "lab" / "scielab", radiance for "rgb", i.e. a debiased :func:`.metrics.rmse`).
    """
    m, r1, r2, w, e, space, p = _prepare(model, ref1, ref2, mask, exposure, space, ppd)
    d = M._wmean(np.nan_to_num(debiased_map(m, r1, r2, w, e, space, p)), w)
    return Debiased(d, math.sqrt(max(d, 0.0)))


def _shift(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``out[y, x] = a[y + dy, x + dx]``, zero outside the frame."""
    pad = [(1, 1), (1, 1)] + [(0, 0)] * (a.ndim - 2)
    p = np.pad(a, pad)
    h, w = a.shape[:2]
    return p[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]


def null_map(ref1: np.ndarray, ref2: np.ndarray, mask: np.ndarray | None = None,
             exposure: float | None = None, space: str = "lab") -> np.ndarray:
    """Per-pixel products distributed like those of a *perfect* model, from the two halves alone.

    A perfect model's products are ``<δ1, δ2>`` with ``δk = f(rk) - f(t)`` independent. The half
    difference ``u = (f(r1) - f(r2)) / 2 = (δ1 - δ2) / 2`` (the truth cancels) has covariance
    ``Σ / 2``; pairing it with an independent neighbour's, ``2 <u_i, u_j>`` has mean 0 and variance
    ``<Σ_i, Σ_j>_F``, that of ``<δ1, δ2>`` where neighbours share the noise level. Each object pixel
    is paired with its right neighbour in the mask, else below, left, above (none: 0). Products on
    distinct pairs are uncorrelated; a pair used twice (rare, at silhouettes) only widens the
    bound. Only for per-pixel f ("lab", "rgb"): S-CIELAB's filter correlates neighbours' noise.

    Args:
        ref1, ref2: ``[H, W, 3]`` two independent ground-truth renders.
        mask: ``[H, W]`` bool / coverage, or None for all pixels.
        exposure: display exposure; None = :func:`combined_exposure` (unused for "rgb").
        space: "lab" or "rgb".

    Returns:
        ``[H, W]`` float64 in the units of :func:`debiased_map`; NaN outside the mask. Its tile sums
        feed :func:`debiased_ceiling`.
    """
    if _space(space) == "scielab":
        raise FieldError("space", "the perfect-model null needs noise independent between pixels, "
                         "which S-CIELAB's filter breaks; use 'lab' or 'rgb'.")
    r1, r2 = _refs(ref1, ref2)
    w = M._weights(mask, r1.shape[:2])
    e = 1.0 if space == "rgb" else _exposure(exposure, r1, r2, w)
    u = (_f(r1, space, e, 1.0) - _f(r2, space, e, 1.0)) / 2.0
    valid = w > 0
    partner = np.zeros_like(u)
    have = np.zeros_like(valid)
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        take = valid & ~have & _shift(valid, dy, dx)
        partner[take] = _shift(u, dy, dx)[take]
        have |= take
    p = 2.0 * _dot(u, partner, space)
    return np.where(valid, np.where(have, p, 0.0), np.nan)


class ReferenceColours(NamedTuple):
    """The model-independent half of :func:`score_maps` for one light: CIELAB and S-CIELAB of
    the two renders and of their mean (keys ``"r1"``, ``"r2"``, ``"rc"``; ``[H, W, 3]``), at the
    display ``exposure`` and ``ppd`` (pixels per degree) they were computed with."""

    lab: dict
    scielab: dict
    exposure: float
    ppd: float


def reference_colours(ref1: np.ndarray, ref2: np.ndarray, mask: np.ndarray | None = None,
                      exposure: float | None = None, ppd: float = M.SCIELAB_PPD) -> ReferenceColours:
    """The references' colours that :func:`score_maps` needs, computed once for many models
    (arguments as :func:`debiased_map`)."""
    r1, r2 = _refs(ref1, ref2)
    w = M._weights(mask, r1.shape[:2])
    p = M._ppd(ppd)
    e = _exposure(exposure, r1, r2, w)
    imgs = {"r1": r1, "r2": r2, "rc": (r1 + r2) / 2.0}
    return ReferenceColours({k: M.linear_srgb_to_lab(M._linear_display(x, e)) for k, x in imgs.items()},
                            {k: M.scielab_lab(M._linear_display(x, e), p) for k, x in imgs.items()},
                            e, p)


def score_maps(model: np.ndarray, ref1: np.ndarray, ref2: np.ndarray,
               mask: np.ndarray | None = None, exposure: float | None = None,
               ppd: float = M.SCIELAB_PPD, refs: ReferenceColours | None = None) -> dict[str, np.ndarray]:
    """Every per-pixel map of one model under one light, with one shared exposure.

    Args:
        model, ref1, ref2, mask, exposure, ppd: as :func:`debiased_map`.
        refs: :func:`reference_colours` of the same arguments, to score many models against one
            light without converting the references again (None: computed here).

    Returns:
        ``[H, W]`` maps, NaN outside the mask: ``"d_lab"``, ``"d_rgb"``, ``"d_scielab"`` (debiased
        products), ``"de00"`` (plain ΔE00 against the combined reference), ``"jnd"`` (1.0 where
        that is below :data:`.metrics.JND`, else 0.0) and ``"scielab"`` (S-CIELAB ΔE00 against the
        combined reference). Feed each to :func:`tile_sums`.
    """
    m, r1, r2, w, e, _, p = _prepare(model, ref1, ref2, mask, exposure, "lab", ppd)
    if refs is None:
        refs = reference_colours(r1, r2, mask, e, p)
    elif refs.exposure != e or refs.ppd != p or refs.lab["r1"].shape != m.shape:
        raise FieldError("refs", "the reference colours were computed for another exposure, "
                         "viewing distance or size; compute them with the same arguments.")
    disp = M._linear_display(m, e)
    lab = refs.lab | {"m": M.linear_srgb_to_lab(disp)}
    s = refs.scielab | {"m": M.scielab_lab(disp, p)}
    de = M.delta_e2000(lab["m"], lab["rc"])
    out = {
        "d_lab": _dot(lab["m"] - lab["r1"], lab["m"] - lab["r2"], "lab"),
        "d_rgb": _dot(m - r1, m - r2, "rgb"),
        "d_scielab": _dot(s["m"] - s["r1"], s["m"] - s["r2"], "lab"),
        "de00": de,
        "jnd": (de < M.JND).astype(np.float64),
        "scielab": M.delta_e2000(s["m"], s["rc"]),
    }
    return {k: np.where(w > 0, v, np.nan) for k, v in out.items()}


def reference_maps(ref1: np.ndarray, ref2: np.ndarray, mask: np.ndarray | None = None,
                   exposure: float | None = None) -> dict[str, np.ndarray]:
    """The model-independent maps of one light: ``"null_lab"``, ``"null_rgb"`` (:func:`null_map`)
    and ``"floor_de00"`` (ΔE00 between the two renders, the plain noise floor), NaN outside the
    mask, with the shared exposure (None = :func:`combined_exposure`)."""
    r1, r2 = _refs(ref1, ref2)
    w = M._weights(mask, r1.shape[:2])
    e = _exposure(exposure, r1, r2, w)
    return {"null_lab": null_map(r1, r2, w, e, "lab"), "null_rgb": null_map(r1, r2, w, e, "rgb"),
            "floor_de00": M.delta_e2000_map(r1, r2, w, e)}


# ---------------------------------------------------------------------------------------------
# Tiles and resamples
# ---------------------------------------------------------------------------------------------

def tile_sums(values: np.ndarray, mask: np.ndarray | None = None, tile: int = TILE) -> TileSums:
    """Per (light, tile) sums ``Σ w v`` and ``Σ w`` of a per-pixel quantity.

    Args:
        values: ``[H, W]`` (one light) or ``[L, H, W]`` per-pixel values (a map of
            :func:`score_maps`); NaN allowed only where the weight is 0.
        mask: ``[H, W]`` (shared) or ``[L, H, W]`` bool / coverage, or None for all pixels.
        tile: tile side in pixels (default 8).

    Returns:
        :class:`TileSums` over the tiles with weight under at least one light, row-major order.
    """
    v = np.asarray(values, np.float64)
    if v.ndim == 2:
        v = v[None]
    if v.ndim != 3 or v.shape[0] == 0:
        raise FieldError("values", f"expected [H, W] or [L, H, W] maps, got shape {v.shape}.")
    n, h, wd = v.shape
    if isinstance(tile, bool) or not isinstance(tile, (int, np.integer)) or tile < 1:
        raise FieldError("tile", f"expected a tile side of at least 1 pixel (an int), got {tile!r}.")
    if mask is not None and np.ndim(mask) == 3:
        if np.shape(mask)[0] != n:
            raise FieldError("mask", f"expected {n} per-light masks, got shape {np.shape(mask)}.")
        w = np.stack([M._weights(mk, (h, wd)) for mk in mask])
    else:
        w = np.broadcast_to(M._weights(mask, (h, wd)), v.shape)
    bad = ~np.isfinite(v) & (w > 0)
    if bad.any():
        raise FieldError("values", f"{int(bad.sum())} non-finite values inside the mask; NaN is only "
                         "allowed where the weight is 0.")
    ph, pw = -h % tile, -wd % tile
    pad = ((0, 0), (0, ph), (0, pw))
    shape = (n, (h + ph) // tile, tile, (wd + pw) // tile, tile)
    sw = np.pad(w, pad).reshape(shape).sum(axis=(2, 4)).reshape(n, -1)
    swv = np.pad(np.where(w > 0, v, 0.0) * w, pad).reshape(shape).sum(axis=(2, 4)).reshape(n, -1)
    keep = sw.sum(axis=0) > 0
    rows, cols = np.divmod(np.flatnonzero(keep), shape[3])
    return TileSums(swv[:, keep], sw[:, keep], np.stack([rows, cols], axis=1) * tile, int(tile))


def _counts(rng: np.random.Generator, n: int, b: int) -> np.ndarray:
    idx = rng.integers(0, n, size=(b, n)) + n * np.arange(b)[:, None]
    return np.bincount(idx.ravel(), minlength=b * n).reshape(b, n)


def _groups(groups, n: int) -> list | None:
    if groups is None:
        return None
    g = list(groups)
    if len(g) != n:
        raise FieldError("groups", f"expected one label per light ({n}), got {len(g)}.")
    return g


def draw_resamples(n_lights: int, n_tiles: int, b: int = B, rng=0, groups=None,
                   resample_lights: bool = False) -> Resamples:
    """Bootstrap draws for ``n_lights`` x ``n_tiles`` (the scheme in the module docstring).

    Args:
        n_lights, n_tiles: L and T of the :class:`TileSums` to be resampled.
        b: number of resamples (default 2000).
        rng: ``numpy.random.Generator`` (advanced) or int seed (default 0).
        groups: one label per light; with ``resample_lights`` lights are drawn within groups.
        resample_lights: also resample the lights (default False: lights fixed).

    Returns:
        :class:`Resamples` with ``tiles`` ``[b, T]`` and ``lights`` ``[b, L]`` int counts.
    """
    for name, v in (("n_lights", n_lights), ("n_tiles", n_tiles), ("b", b)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise FieldError(name, f"expected a positive int, got {v!r}.")
    g = _groups(groups, n_lights)
    r = _rng(rng)
    tiles = _counts(r, n_tiles, b)
    lights = np.ones((b, n_lights), np.int64)
    if resample_lights:
        labels = [0] * n_lights if g is None else g
        for lab in dict.fromkeys(labels):
            idx = np.array([i for i, x in enumerate(labels) if x == lab])
            lights[:, idx] = _counts(r, len(idx), b)
    return Resamples(tiles, lights)


def _resamples(res, sums: TileSums, b, rng, groups, resample_lights) -> Resamples:
    if res is None:
        return draw_resamples(sums.n_lights, sums.n_tiles, b, rng, groups, resample_lights)
    if res.tiles.shape[1] != sums.n_tiles or res.lights.shape[1] != sums.n_lights:
        raise FieldError("resamples", f"drawn for {res.lights.shape[1]} lights x "
                         f"{res.tiles.shape[1]} tiles, the sums have {sums.n_lights} x "
                         f"{sums.n_tiles}; draw them with draw_resamples(L, T).")
    return res


# ---------------------------------------------------------------------------------------------
# Intervals
# ---------------------------------------------------------------------------------------------

def _ratio(num, den):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def _stats(sums: TileSums, res: Resamples, groups, root: bool) -> dict:
    """``{key: (point, draws [B])}`` for "overall", ("light", l) and ("group", label)."""
    tc = res.tiles.astype(np.float64)
    a, w = tc @ sums.wv.T, tc @ sums.w.T            # [B, L] per-light sums of each resample
    lc = res.lights.astype(np.float64)
    f = (lambda d: np.sqrt(np.maximum(d, 0.0))) if root else (lambda d: d)
    out = {}
    sel = {"overall": np.ones(sums.n_lights, bool)}
    for lab in dict.fromkeys(groups or []):
        sel[("group", lab)] = np.array([x == lab for x in groups])
    for key, s in sel.items():
        point = _ratio(sums.wv[s].sum(), sums.w[s].sum())
        draws = _ratio((lc[:, s] * a[:, s]).sum(1), (lc[:, s] * w[:, s]).sum(1))
        out[key] = (float(f(point)), f(draws))
    for i in range(sums.n_lights):
        out[("light", i)] = (float(f(_ratio(sums.wv[i].sum(), sums.w[i].sum()))),
                             f(_ratio(a[:, i], w[:, i])))
    return out


def _interval(point: float, draws: np.ndarray, level: float) -> Interval:
    ok = np.isfinite(draws)
    if not ok.any():
        return Interval(point, math.nan, math.nan, level)
    lo, hi = np.percentile(draws[ok], [50.0 * (1 - level), 50.0 * (1 + level)])
    return Interval(point, float(lo), float(hi), level)


def _pack(stats: dict, n: int, groups, level: float) -> Intervals:
    return Intervals(_interval(*stats["overall"], level),
                     tuple(_interval(*stats[("light", i)], level) for i in range(n)),
                     {lab: _interval(*stats[("group", lab)], level)
                      for lab in dict.fromkeys(groups or [])})


def error_intervals(sums: TileSums, groups: Sequence[str] | None = None, *, root: bool = True,
                    level: float = LEVEL, resamples: Resamples | None = None, b: int = B, rng=0,
                    resample_lights: bool = False) -> Intervals:
    """An error (or share) with bootstrap intervals, overall, per light and per group.

    Args:
        sums: :class:`TileSums` of one quantity (e.g. ``score_maps(...)["d_lab"]`` over lights).
        groups: one label per light, or None.
        root: True for debiased sums (statistic ``sqrt(max(D, 0))``); False for plain means
            (ΔE00, JND share, S-CIELAB).
        level: two-sided interval level (default 0.9).
        resamples: draws to use (pass the same ones to pair with other quantities); None = draw
            ``b`` with ``rng`` and ``resample_lights`` (see :func:`draw_resamples`).

    Returns:
        :class:`Intervals`; a light's interval resamples only its tiles.
    """
    lv = _level(level)
    g = _groups(groups, sums.n_lights)
    res = _resamples(resamples, sums, b, rng, g, resample_lights)
    return _pack(_stats(sums, res, g, root), sums.n_lights, g, lv)


def look_intervals(model: TileSums, lambert: TileSums, groups: Sequence[str] | None = None, *,
                   root: bool = True, level: float = LEVEL, resamples: Resamples | None = None,
                   b: int = B, rng=0, resample_lights: bool = False) -> Intervals:
    """The look score ``1 - E(model) / E(Lambert)`` with paired bootstrap intervals.

    Both errors are computed from the same resamples, so the noise they share cancels. The point
    estimate is :func:`.metrics.look_score` of the point errors; resamples where Lambert's error is
    ~0 are left out (NaN when all are).

    Args:
        model, lambert: :class:`TileSums` of the same quantity, same tiles (same mask and tile).
        groups, root, level, resamples, b, rng, resample_lights: as :func:`error_intervals`.

    Returns:
        :class:`Intervals` of the look score (1 = perfect, 0 = Lambert).
    """
    lv = _level(level)
    _same_tiles("lambert", model, lambert)
    g = _groups(groups, model.n_lights)
    res = _resamples(resamples, model, b, rng, g, resample_lights)
    sm, sl = _stats(model, res, g, root), _stats(lambert, res, g, root)
    out = {}
    for key, (pm, dm) in sm.items():
        pl, dl = sl[key]
        point = M.look_score(pm, pl) if math.isfinite(pm) and math.isfinite(pl) else math.nan
        with np.errstate(invalid="ignore", divide="ignore"):
            out[key] = (point, np.where(dl > 1e-6, 1.0 - dm / np.where(dl > 1e-6, dl, 1.0), np.nan))
    return _pack(out, model.n_lights, g, lv)


def select_paired(candidates: Sequence[TileSums], margin: float = MARGIN, *, root: bool = True,
                  level: float = LEVEL, resamples: Resamples | None = None, b: int = B, rng=0,
                  groups: Sequence[str] | None = None,
                  resample_lights: bool = False) -> Selection:
    """The cheapest candidate as good as the best, within ``margin``, by a paired bootstrap.

    E_best is the candidate with the lowest point error. Every candidate's E_k - E_best is
    computed on the same resamples (the noise of the shared reference cancels); the choice is the
    first (cheapest) k whose upper bound (the ``(1 + level) / 2`` quantile, 0.95 by default) is
    below ``margin``. The best always qualifies, so there is always a choice.

    Args:
        candidates: :class:`TileSums` per candidate, cheapest first, same tiles.
        margin: practical margin in the error's units (default 0.5 debiased ΔE*ab), >= 0.
        root, level, resamples, b, rng, groups, resample_lights: as :func:`error_intervals`
            (groups only stratify the light resampling).

    Returns:
        :class:`Selection`.
    """
    cands = list(candidates)
    if not cands:
        raise FieldError("candidates", "none given; pass one TileSums per candidate, cheapest first.")
    for i, c in enumerate(cands[1:], 1):
        _same_tiles(f"candidates[{i}]", cands[0], c)
    mg = float(margin)
    if not math.isfinite(mg) or mg < 0:
        raise FieldError("margin", f"expected a finite margin >= 0 (default {MARGIN}), "
                         f"got {margin!r}.")
    lv = _level(level)
    g = _groups(groups, cands[0].n_lights)
    res = _resamples(resamples, cands[0], b, rng, g, resample_lights)
    st = [_stats(c, res, None, root)["overall"] for c in cands]
    best = int(np.argmin([p for p, _ in st]))
    errors = tuple(_interval(p, d, lv) for p, d in st)
    diffs = tuple(_interval(p - st[best][0], d - st[best][1], lv) for p, d in st)
    choice = next(i for i, d in enumerate(diffs) if i == best or d.high < mg)
    return Selection(choice, best, errors, diffs, mg)


# ---------------------------------------------------------------------------------------------
# Ceilings and spp
# ---------------------------------------------------------------------------------------------

def plain_ceiling(floor_de00: float, lambert_de00: float, threshold: float = 0.9) -> Ceiling:
    """The plain-ΔE00 look score of a perfect model: ``1 - (floor / 2) / E_Lambert``.

    A perfect model scored against the combined reference sees its noise, half the scale of the
    difference between the two halves (σ/√2 against σ√2), so its mean ΔE00 is ≈ floor / 2.

    Args:
        floor_de00: mean ΔE00 between ref1 and ref2 (``reference_maps(...)["floor_de00"]``).
        lambert_de00: plain mean ΔE00 of the Lambert fit against the combined reference.
        threshold: the look a ceiling must reach (default 0.9).

    Returns:
        :class:`Ceiling` (value NaN, ``below`` False, when Lambert's error is ~0).
    """
    f = float(floor_de00)
    if not math.isfinite(f) or f < 0:
        raise FieldError("floor_de00", f"expected a finite mean ΔE00 >= 0, got {floor_de00!r}.")
    v = M.look_score(f / 2.0, lambert_de00)
    return Ceiling(v, f / 2.0, bool(v < threshold))


def debiased_ceiling(null: TileSums, lambert: TileSums, *, level: float = LEVEL,
                     resamples: Resamples | None = None, b: int = B, rng=0,
                     groups: Sequence[str] | None = None, resample_lights: bool = False,
                     threshold: float = 0.9) -> Ceiling:
    """The debiased look score a perfect model could get against this reference.

    A perfect model has ``E[D] = 0`` but its estimate ``D0 = mean <δ1, δ2>`` scatters around 0.
    Definition: ``U² = the (1 + level) / 2 quantile of D0`` (0.95 by default), estimated by the
    bootstrap of the :func:`null_map` sums (same distribution as D0's products) centred on their
    own mean; the ceiling is ``look_score(U, sqrt(D_Lambert))``. So a perfect model's debiased error
    exceeds U, and its look falls below the ceiling, with probability (1 - level) / 2: U is the
    smallest error this reference resolves.

    Args:
        null: :class:`TileSums` of :func:`null_map` (``reference_maps(...)["null_lab"]``).
        lambert: :class:`TileSums` of the Lambert fit's debiased map in the same space and tiles.
        level, resamples, b, rng, groups, resample_lights: as :func:`error_intervals`.
        threshold: the look a ceiling must reach (default 0.9).

    Returns:
        :class:`Ceiling` with ``perfect_error`` = U.
    """
    lv = _level(level)
    _same_tiles("lambert", null, lambert)
    g = _groups(groups, null.n_lights)
    res = _resamples(resamples, null, b, rng, g, resample_lights)
    p0, d0 = _stats(null, res, None, False)["overall"]
    d0 = d0[np.isfinite(d0)]
    q = float(np.percentile(d0 - p0, 50.0 * (1 + lv))) if d0.size else math.nan
    u = math.sqrt(max(q, 0.0))
    dl = lambert.mean()
    v = M.look_score(u, math.sqrt(max(dl, 0.0))) if math.isfinite(u) else math.nan
    return Ceiling(v, u, bool(v < threshold))


def spp_for_half_width(half_width: float, spp: float,
                       target: float = TARGET_HALF_WIDTH) -> int:
    """The spp at which the look score's interval half-width reaches ``target``.

    Assumes half-width ∝ 1/√spp: ``ceil(spp * (half_width / target)²)``. That holds where reference
    noise dominates the interval; the part from the spread of the error over tiles (and lights)
    does not shrink with spp, so re-measure after rendering (this is then a lower bound).

    Args:
        half_width: the interval half-width measured at ``spp`` (``Interval.half_width``), > 0.
        spp: samples per pixel of the references it was measured with, > 0.
        target: the half-width wanted (default 0.02), > 0.

    Returns:
        spp as an int >= 1 (below ``spp`` when the interval is already narrower than the target).
    """
    hw = _positive("half_width", half_width, " Pass Interval.half_width of the look score.")
    n = _positive("spp", spp)
    t = _positive("target", target, f" The default is ±{TARGET_HALF_WIDTH}.")
    return max(1, math.ceil(n * (hw / t) ** 2 - 1e-9))
