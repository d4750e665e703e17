"""Every default setting, declared once: :class:`~difftrans.fit.FitConfig`,
:class:`~difftrans.passes.PassOptions`, the CLI, the study and the bench read them from here.

Sample counts are samples per pixel; resolutions are texels per side; seeds are Mitsuba sampler
seeds (the scoring references are one stream, :data:`SCORE_SEED`, split into even and odd passes).
"""

from __future__ import annotations

__all__ = ["TRAIN_SPP", "SCORE_SPP", "TRUTH_SEED", "SCORE_SEED", "FOLDS", "MIN_SCORE_SPP",
           "TARGET_HALF_WIDTH", "MARGIN", "RENDER_NOISE_DE", "BACKDROP_SEED", "STEPS", "LR",
           "OPTIMIZER", "LOSS", "TOL", "SUPERSAMPLE", "SHADOW_RESOLUTION", "UV_RESOLUTION", "DEMO_QUICK",
           "BACKDROP_SPP", "MAX_HITS", "THICKNESS_RAYS", "THICKNESS_DISTANCE", "DEMO"]

#: training ground truth (noisy is fine: the fit averages over many pixels and lights)
TRAIN_SPP = 64
#: scoring reference, split into two independent halves
SCORE_SPP = 4096
#: sampler seed of the training ground truth
TRUTH_SEED = 0
#: stream seed of the scoring references (their two halves are its even and odd passes;
#: independent of the training renders' stream)
SCORE_SEED = 1001
#: sampler seed of the fog backdrop layer (L0)
BACKDROP_SEED = 7

#: the optimiser's iteration cap (fits stop on their convergence test; see difftrans.fit.optimize),
#: Adam's learning rate, the optimiser (``auto``: Levenberg–Marquardt for small models, L-BFGS-B
#: for tables), the loss (``log``: measured to generalise better than the score's own ``lab`` on
#: the skin sphere ring — the view-dependent table's cross-validated look 0.82 against 0.74, each
#: with its penalty weights chosen by nested cross-validation, BENCHMARKS.md), the relative
#: decrease that counts as converged
STEPS = 300
LR = 0.05
OPTIMIZER = "auto"
LOSS = "log"
TOL = 1e-5

#: k×k camera rays per pixel of the G-buffer (models box-filter them like the film)
SUPERSAMPLE = 1
#: light-space depth / shadow map texels per side
SHADOW_RESOLUTION = 512
#: texture-space (UV atlas) map texels per side
UV_RESOLUTION = 128
#: samples per pixel of the fog backdrop layer
BACKDROP_SPP = 64
#: most volume crossings followed along one ray
MAX_HITS = 64
#: the local-thickness pass: rays per vertex, occlusion distance in mm (0: the object's radius)
THICKNESS_RAYS = 64
THICKNESS_DISTANCE = 0.0

#: cross-validation folds by light (each fold holds out lights spread over directions); 0 = the
#: scene's own train / held-out split
FOLDS = 4
#: adaptive scoring references: start spp, target half-width of the look score's interval, growth
MIN_SCORE_SPP = 256
TARGET_HALF_WIDTH = 0.02
#: ``difftrans render``'s stopping rule: RMS noise of each light's image, ΔE*ab (under half a JND)
RENDER_NOISE_DE = 1.0
#: ``auto``: the practical margin, debiased ΔE*ab, within which the cheapest candidate is as good
MARGIN = 0.5

#: ``difftrans demo`` (``make demo``): a job that finishes in a couple of minutes on 2 cores
DEMO = {"scene": "skin_sphere", "spp": 64, "score_spp": 1024, "steps": 200, "shadow_resolution": 256,
        "uv_resolution": 64, "folds": 2}
#: ``difftrans demo --quick``: the same scene at 32² comparing three cheap models (a couple of
#: minutes on 2 cores, measured in the README's quick start), then the GLSL export
DEMO_QUICK = {"scene": "skin_sphere", "res": 32, "spp": 32, "score_spp": 256, "steps": 200,
              "shadow_resolution": 128, "uv_resolution": 32, "folds": 2,
              "models": ("lambert", "wrap", "depthmap")}
