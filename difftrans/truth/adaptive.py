"""A render's own stopping rule: every light is rendered until the noise of its image, in
perceptual units, is below a target (``difftrans render``'s default).

Without a model to score there is no look-score interval to tighten (that rule is the fitter's,
:func:`~difftrans.fit.fitting.refine_references`); what a user of a ground-truth image needs is
that its noise is invisible. The noise is measured from the two independent halves of the render
(:class:`~difftrans.truth.Halves`): the mean ``m = (a + b) / 2`` differs from the converged image
by a zero-mean error with the distribution of ``(a − b) / 2``, so

    noise ΔE*ab = sqrt(mean_w |Lab(a) − Lab(b)|²) / 2,

with both halves shown at one exposure (:func:`~difftrans.metrics.robust_exposure_from` of ``m``,
clipped to [0, 1] as every metric does), ``w`` the film coverage. It is an RMS over the object:
a few noisy pixels in a dark region are allowed, a visibly grainy image is not. ΔE*ab (CIE 1976)
rather than ΔE00 because it adds in quadrature; 1 ΔE*ab is under half a just-noticeable difference.
"""

from __future__ import annotations

import numpy as np

from .. import defaults
from ..errors import FieldError
from ..metrics import linear_srgb_to_lab, robust_exposure_from
from .render import Halves, Truth, render_progressive

__all__ = ["image_noise_de", "render_adaptive"]


def image_noise_de(h: Halves) -> np.ndarray:
    """[L] RMS ΔE*ab of each light's mean image's noise (see the module); 0 for a black light."""
    w = np.asarray(h.alpha, np.float64)
    out = np.zeros(len(h.lights))
    if not np.any(w > 0):
        return out
    for i in range(len(h.lights)):
        a, b = np.asarray(h.a[i], np.float64), np.asarray(h.b[i], np.float64)
        m = 0.5 * (a + b)
        if not np.any(m[w > 0] > 0):
            continue  # nothing to converge: a black image has no noise
        e = robust_exposure_from(m, w)
        la = linear_srgb_to_lab(np.clip(a * e, 0.0, 1.0))
        lb = linear_srgb_to_lab(np.clip(b * e, 0.0, 1.0))
        d2 = np.sum((la - lb) ** 2, axis=-1)
        out[i] = 0.5 * np.sqrt(np.sum(w * d2) / np.sum(w))
    return out


def render_adaptive(scene, lights=None, *, target: float = defaults.RENDER_NOISE_DE,
                    max_spp: int = defaults.SCORE_SPP, min_spp: int = defaults.MIN_SCORE_SPP,
                    seed: int = 0, pass_spp: int | None = None, desc: str | None = None) -> Truth:
    """Per-light ground truth rendered progressively until :func:`image_noise_de` ≤ ``target``
    (rounds of doubling spp from ``min_spp``) or ``max_spp``.

    Returns:
        :class:`~difftrans.truth.Truth` of the mean of both halves, ``spp`` = the largest spp any
        light reached; ``meta`` adds ``spp_per_light``, ``stopped`` (``rule`` or ``cap``),
        ``noise_de`` (each light's final noise) and ``target``.

    Raises:
        ValueError: ``target`` not a finite number > 0 (or a render argument out of range).
    """
    if not (isinstance(target, int | float) and np.isfinite(target) and target > 0):
        raise FieldError("target", f"the noise target is an RMS ΔE*ab > 0 (e.g. 1.0), got {target!r}.")
    if pass_spp is None:  # passes small enough that the first round and the cap are whole pass pairs
        from .settings import default_pass_spp

        pass_spp = max(1, min(default_pass_spp(scene), min(min_spp, max_spp) // 2))
    h = render_progressive(scene, lights, stop=lambda hv: image_noise_de(hv) <= target,
                           max_spp=max_spp, min_spp=min(min_spp, max_spp), seed=seed, pass_spp=pass_spp,
                           desc=desc or f"render {scene.name} until noise <= {target} ΔE*ab")
    noise = image_noise_de(h)
    meta = {"pass_spp": int(h.pass_spp), "passes": [int(p) for p in h.passes],
            "spp_per_light": [int(s) for s in h.spp], "stopped": [str(s) for s in h.stopped],
            "noise_de": [float(n) for n in noise], "target": float(target), "settings": h.settings}
    return Truth(images=h.full.astype(np.float32), alpha=h.alpha, lights=tuple(h.lights),
                 spp=int(np.max(h.spp)), seed=int(seed), seconds=np.asarray(h.seconds, float),
                 cached=np.asarray(h.cached_passes) >= np.asarray(h.passes), layer=h.layer, meta=meta,
                 settings=h.settings)
