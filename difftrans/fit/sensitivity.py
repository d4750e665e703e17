"""How many samples the *training* ground truth needs: fit at several spp, score every fit against
the same references, and keep the smallest spp whose held-out look the larger ones do not move.

The training renders of one light at 16, 64 and 256 spp are prefixes of one cached stream
(:func:`difftrans.truth.render_truth` with one seed), so the measurement renders each light once
at the largest spp. ``difftrans fit --spp auto`` runs it before the fit; the bench records it on a
low- and a high-albedo scene.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import FieldError
from ..render.registry import baseline_model, make_model
from ..scene import Scene
from ..truth import render_truth
from .fitting import FitConfig, fit_model, prepare_data

__all__ = ["training_spp_sensitivity", "SPPS"]

#: the training spp tried, smallest first
SPPS = (16, 64, 256)


def training_spp_sensitivity(scene: Scene, cfg: FitConfig, model: str = "wrap", spps=SPPS,
                             tolerance: float | None = None) -> dict:
    """Fit ``model`` (and the Lambert baseline) on training renders at each of ``spps`` and
    score each on the same references (``cfg``'s folds, fixed-spp references).

    Returns:
        {"spps", "looks" (debiased look per spp), "intervals" (per spp, [low, high]),
        "chosen": the smallest spp whose look is within ``tolerance`` (default ``cfg.target``) of
        the look at the largest spp, "tolerance", "model"}.
    """
    spps = sorted(int(s) for s in spps)
    if not spps or spps[0] < 1:
        raise FieldError("spps", f"expected training spp values >= 1, got {spps!r}.")
    tol = cfg.target if tolerance is None else float(tolerance)
    base = replace(cfg, spp=spps[-1], adaptive=False, score_spp=max(cfg.min_score_spp, 2),
                   restarts=0)
    probe = make_model(model)
    lam = baseline_model("object")
    data = prepare_data(scene, probe.passes | lam.passes, base)
    probe, lam = make_model(model, data.prior), baseline_model("object", data.prior)
    looks, ivs = [], []
    for spp in spps:
        targets = render_truth(scene, data.fit_lights, spp=spp, seed=cfg.truth_seed,
                               desc=f"ground truth {spp} spp").images
        d = replace(data, targets=targets, train_spp=spp)
        fm = fit_model(probe, d, base, desc=f"{model} @ {spp} spp", final=False)
        fl = fit_model(lam, d, base.baseline(), desc=f"lambert @ {spp} spp", final=False)
        look = d.scorer.look(fm.scores, fl.scores).overall
        looks.append(look.estimate)
        ivs.append([look.low, look.high])
    ref = looks[-1]
    chosen = next(s for s, v in zip(spps, looks, strict=True) if np.isfinite(v) and abs(v - ref) <= tol)
    return {"model": model, "spps": spps, "looks": looks, "intervals": ivs, "chosen": int(chosen),
            "tolerance": tol, "score_spp": [int(x) for x in data.scorer.spp]}
