"""Scoring fitted models against the noisy Monte Carlo reference: aligned coverage, the debiased
error and look score with intervals over image tiles × lights, per light-direction class, the
ceiling a perfect model would reach, and the paired selection of the cheapest adequate model.

Conventions (the estimators are :mod:`difftrans.estimate`; its conventions apply):

* The reference of every scored light is two independent halves ``r1``, ``r2`` (the even and odd
  passes of one render stream, :func:`difftrans.truth.render_halves`); plain metrics (ΔE00, JND
  share, FLIP, S-CIELAB) are against their mean, debiased ones use the product of the two.
* **Aligned coverage.** The film box-filters its pixels, so a silhouette pixel of the reference is
  ``coverage × radiance``; a model evaluated at pixel centres is all or nothing there. Scores use
  the coverage ``c`` of a k×k supersampled object mask (:data:`COVERAGE_SUPERSAMPLE`) and compare
  the model's image scaled to the film, ``m · c / c_model`` (``c_model``: the model's own resolved
  coverage), on the pixels the model covers, weighted by ``c``. A perfect model then scores ~0 on
  silhouettes instead of ~2.8 ΔE00.
* **Direction classes** (:func:`direction_class`): the angle between the directions from the
  object's centre to the light and to the camera: front < 60°, side < 120°, grazing < 150°, back.
* **Headline score**: the debiased look ``1 − √D(model)/√D(Lambert)`` in CIELAB (RMS ΔE*ab), with
  its paired percentile interval (tiles resampled, :data:`LEVEL` two-sided); plain ΔE00 beside it.

Units: debiased errors in ΔE*ab (lab, scielab) or radiance (rgb); plain ΔE00; shares unitless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import estimate as E
from .. import metrics
from ..errors import FieldError

__all__ = ["DIRECTIONS", "direction_class", "light_angles", "Scorer", "Scores", "COVERAGE_SUPERSAMPLE",
           "LEVEL", "interval_dict"]

DIRECTIONS = ("front", "side", "grazing", "back")
_EDGES = (60.0, 120.0, 150.0)
#: sub-samples per pixel side of the coverage the scores are weighted by (the film's box filter)
COVERAGE_SUPERSAMPLE = 4
LEVEL = E.LEVEL
#: per-pixel maps kept as tile sums (see :func:`difftrans.estimate.score_maps`)
_MAPS = ("d_lab", "d_rgb", "d_scielab", "de00", "jnd", "scielab")


def direction_class(angle_deg: float) -> str:
    """``front`` / ``side`` / ``grazing`` / ``back`` for the light–view angle in degrees."""
    for name, edge in zip(DIRECTIONS, _EDGES, strict=False):
        if angle_deg < edge:
            return name
    return DIRECTIONS[-1]


def light_angles(scene, names) -> np.ndarray:
    """[L] angles (degrees) between the directions from the object's centre to each light and to
    the camera (a directional light comes from −direction)."""
    c = np.asarray(scene.mesh.bounding_sphere[0], float)
    view = np.asarray(scene.camera.origin, float) - c
    view /= max(np.linalg.norm(view), 1e-12)
    out = []
    for n in names:
        lt = scene.light(n)
        d = -np.asarray(lt.direction, float) if lt.type == "directional" else np.asarray(lt.position, float) - c
        d /= max(np.linalg.norm(d), 1e-12)
        out.append(math.degrees(math.acos(float(np.clip(d @ view, -1.0, 1.0)))))
    return np.asarray(out)


def interval_dict(iv: E.Interval) -> dict:
    return {"estimate": iv.estimate, "low": iv.low, "high": iv.high, "level": iv.level}


def _intervals_dict(ivs: E.Intervals, names) -> dict:
    return {**interval_dict(ivs.overall),
            "per_light": {n: interval_dict(i) for n, i in zip(names, ivs.per_light, strict=True)},
            "per_direction": {g: interval_dict(i) for g, i in ivs.per_group.items()}}


@dataclass
class Scores:
    """One model's images of the scored lights, scored.

    Attributes:
        sums: per-pixel map name -> :class:`~difftrans.estimate.TileSums` over the scored lights.
        plain: per light, :func:`difftrans.metrics.score` against the combined reference
            (``delta_e00_mean``, ``jnd_share``, ``flip_mean``, ``rmse``, ``rel_rmse``, ``ssim``).
        images: [L, H, W, 3] the model's images aligned to the film (what was scored).
    """

    sums: dict
    plain: list
    images: np.ndarray

    @property
    def plain_mean(self) -> dict:
        return {k: float(np.mean([r[k] for r in self.plain])) for k in self.plain[0]}


@dataclass
class Scorer:
    """The references of the scored lights and how images are scored against them.

    Attributes:
        lights: the scored light names, in order.
        r1, r2: [L, H, W, 3] the two independent halves.
        spp: [L] samples per pixel of each light's reference (both halves together).
        stopped: [L] why each reference stopped (``fixed``, ``rule``, ``cap``, ``spread``).
        coverage: [H, W] the film's object coverage; film: [H, W] the scale from the model's
            coverage to it; weight: [H, W] the scoring weight (coverage where the model covers).
        groups: [L] direction class per light; angles: [L] degrees.
    """

    lights: tuple
    r1: np.ndarray
    r2: np.ndarray
    spp: np.ndarray
    stopped: tuple
    coverage: np.ndarray
    film: np.ndarray
    weight: np.ndarray
    groups: tuple
    angles: np.ndarray
    tile: int = E.TILE
    ppd: float = metrics.SCIELAB_PPD
    level: float = LEVEL
    b: int = E.B
    seed: int = 0
    settings: dict = field(default_factory=dict)
    _ref: dict = field(default_factory=dict, repr=False)

    @property
    def combined(self) -> np.ndarray:
        return 0.5 * (self.r1 + self.r2)

    def with_references(self, r1, r2, spp, stopped) -> Scorer:
        """The same scorer over new (longer) references."""
        return Scorer(self.lights, np.asarray(r1), np.asarray(r2), np.asarray(spp), tuple(stopped),
                      self.coverage, self.film, self.weight, self.groups, self.angles, self.tile,
                      self.ppd, self.level, self.b, self.seed, self.settings)

    def restrict(self, names) -> Scorer:
        """The scorer of the lights ``names`` only (their references, classes and angles)."""
        idx = [self.lights.index(n) for n in names]
        return Scorer(tuple(names), self.r1[idx], self.r2[idx], np.asarray(self.spp)[idx],
                      tuple(self.stopped[i] for i in idx), self.coverage, self.film, self.weight,
                      tuple(self.groups[i] for i in idx), np.asarray(self.angles)[idx], self.tile,
                      self.ppd, self.level, self.b, self.seed, self.settings)

    # ---- shared by every model -----------------------------------------------------------
    def exposure(self, i: int) -> float:
        if ("exposure", i) not in self._ref:
            self._ref[("exposure", i)] = E.combined_exposure(self.r1[i], self.r2[i], self.weight)
        return self._ref[("exposure", i)]

    def reference(self) -> dict:
        """Model-independent sums: ``null_lab`` (a perfect model's debiased products) and
        ``floor_de00``; and the plain noise floor per light (``floor``: metrics of r1 vs r2)."""
        if "maps" not in self._ref:
            maps = [E.reference_maps(a, b, self.weight, self.exposure(i))
                    for i, (a, b) in enumerate(zip(self.r1, self.r2, strict=True))]
            self._ref["maps"] = {k: E.tile_sums(np.stack([m[k] for m in maps]), self.weight, self.tile)
                                 for k in ("null_lab", "floor_de00")}
            self._ref["floor"] = [metrics.noise_floor(a, b, self.weight)
                                  for a, b in zip(self.r1, self.r2, strict=True)]
        return self._ref["maps"] | {"floor": self._ref["floor"]}

    def resamples(self) -> E.Resamples:
        """One bootstrap draw shared by every score of this reference (so all are paired)."""
        if "res" not in self._ref:
            t = self.reference()["null_lab"].n_tiles
            self._ref["res"] = E.draw_resamples(len(self.lights), t, self.b, self.seed)
        return self._ref["res"]

    def colours(self, i: int) -> E.ReferenceColours:
        """The references' colours under light ``i`` (converted once, shared by every model)."""
        if ("colours", i) not in self._ref:
            self._ref[("colours", i)] = E.reference_colours(self.r1[i], self.r2[i], self.weight,
                                                            self.exposure(i), self.ppd)
        return self._ref[("colours", i)]

    # ---- one model -----------------------------------------------------------------------
    def align(self, images: np.ndarray) -> np.ndarray:
        """Model images [L, H, W, 3] at pixel centres → the film's box filter (see the module)."""
        return np.asarray(images, np.float64) * self.film[None, ..., None]

    def score(self, images: np.ndarray) -> Scores:
        """Score a model's images of the scored lights (in :attr:`lights` order)."""
        imgs = self.align(images)
        if imgs.shape != self.r1.shape:
            raise FieldError("images", f"expected {self.r1.shape} (one per scored light), got {imgs.shape}.")
        maps = [E.score_maps(m, a, b, self.weight, self.exposure(i), self.ppd, self.colours(i))
                for i, (m, a, b) in enumerate(zip(imgs, self.r1, self.r2, strict=True))]
        sums = {k: E.tile_sums(np.stack([m[k] for m in maps]), self.weight, self.tile) for k in _MAPS}
        plain = [metrics.score(m, 0.5 * (a + b), self.weight, self.exposure(i))
                 for i, (m, a, b) in enumerate(zip(imgs, self.r1, self.r2, strict=True))]
        return Scores(sums, plain, imgs)

    def look(self, model: Scores, lambert: Scores, key: str = "d_lab", root: bool = True) -> E.Intervals:
        return E.look_intervals(model.sums[key], lambert.sums[key], self.groups, root=root,
                                level=self.level, resamples=self.resamples())

    def error(self, model: Scores, key: str = "d_lab", root: bool = True) -> E.Intervals:
        return E.error_intervals(model.sums[key], self.groups, root=root, level=self.level,
                                 resamples=self.resamples())

    def select(self, candidates: list[Scores], margin: float = E.MARGIN) -> E.Selection:
        """The cheapest candidate (list order) whose paired upper bound on E − E_best is below
        ``margin`` debiased ΔE*ab."""
        return E.select_paired([c.sums["d_lab"] for c in candidates], margin, level=self.level,
                               resamples=self.resamples())

    def ceilings(self, lambert: Scores) -> dict:
        ref = self.reference()
        deb = E.debiased_ceiling(ref["null_lab"], lambert.sums["d_lab"], level=self.level,
                                 resamples=self.resamples())
        plain = E.plain_ceiling(ref["floor_de00"].mean(), lambert.sums["de00"].mean())
        return {"debiased": {"value": deb.value, "perfect_error": deb.perfect_error, "below_0.9": deb.below},
                "plain_de00": {"value": plain.value, "perfect_error": plain.perfect_error,
                               "below_0.9": plain.below}}

    def summary(self, model: Scores, lambert: Scores) -> dict:
        """Every score of a model, JSON-ready, with intervals (overall, per light, per direction)."""
        names = self.lights
        out = {
            "debiased_lab": _intervals_dict(self.error(model), names),
            "look": _intervals_dict(self.look(model, lambert), names),
            "debiased_scielab": _intervals_dict(self.error(model, "d_scielab"), names),
            "look_scielab": _intervals_dict(self.look(model, lambert, "d_scielab"), names),
            "debiased_rmse": _intervals_dict(self.error(model, "d_rgb"), names),
            "plain_de00": _intervals_dict(self.error(model, "de00", root=False), names),
            "plain_look": _intervals_dict(self.look(model, lambert, "de00", root=False), names),
            "jnd_share": _intervals_dict(self.error(model, "jnd", root=False), names),
            "scielab_de00": _intervals_dict(self.error(model, "scielab", root=False), names),
            "flip": float(np.mean([r["flip_mean"] for r in model.plain])),
            "ceiling": self.ceilings(lambert),
        }
        return out

    def describe(self) -> dict:
        """The reference's settings, for reports."""
        return {"lights": list(self.lights), "spp": [int(s) for s in self.spp],
                "stopped": list(self.stopped), "directions": dict(zip(self.lights, self.groups, strict=True)),
                "angles_deg": [round(float(a), 2) for a in self.angles], "tile": self.tile,
                "ppd": self.ppd, "level": self.level, "bootstrap": self.b,
                "coverage_supersample": COVERAGE_SUPERSAMPLE, "truth": self.settings}
