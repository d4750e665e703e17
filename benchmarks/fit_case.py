"""The fit benchmark's case, shared by the scripts in ``benchmarks/`` (fit_convergence,
lut_weights, learned_directions, learned_budget): the scene file and the study's claim settings
at a 64² claim view.

Training truth 32 spp in two halves (16-spp passes), 4 folds by light, 512² light maps, 64²
atlas; scoring references adaptive two-half renders from 64 to 1024 spp, aiming at ±0.02 on the
look (:func:`difftrans.study.claim.claim`'s settings).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

#: the skin1 sphere under 8 directional ring lights (plus the study's light above)
SCENE = Path(__file__).resolve().parent / "scenes" / "skin_sphere_sun.toml"


def case_configs(**fit):
    """(fit config, score config) of the case; ``fit``: further FitConfig fields of the fits
    (``steps``, ``loss``, ``optimizer`` …), applied before the score config is derived."""
    from difftrans.fit import FitConfig
    from difftrans.passes import PassOptions

    cfg = FitConfig(spp=32, score_spp=2, adaptive=False, folds=4,
                    passes=PassOptions(shadow_resolution=512, uv_resolution=64), pass_spp=16, **fit)
    return cfg, replace(cfg, spp=1, score_spp=1024, adaptive=True, min_score_spp=64, target=0.02,
                        pass_spp=None)
