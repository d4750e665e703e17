"""One study case (scene × material): its scene at the claim resolution and light ring, the
candidate families from the model registry, and the two views its fits and scores use.

* **Scene.** The preset at the claim resolution (the shorter image side scaled to ``res``, the
  aspect kept), with the material replaced (``with_material``; skin1 behind a rough dielectric
  is ``marble_dielectric`` with skin1). Lights (:func:`study_lights`): the preset's own ring when
  its lights already span the four direction classes (front, side, grazing, back; the object
  presets' 8-light rings at 10–35° elevation do), otherwise a ring of the same lights about the
  camera's up axis is added (the fog preset's ring circles the view axis: all its lights are
  front lights; a fog before a backdrop is not ring-lit from behind, the backdrop would shadow
  it, so its own ring is kept and only the light above is added); and one light straight above
  the object (along the camera's up vector, at the ring's distance and intensity).
* **Families** (:func:`families`): every model of the registry for the scene's kind; a family's
  candidates are its ``auto`` candidates of the registry's quick list, at most ``per_family`` of
  them (cheapest first; the whole quick list where that would leave fewer than three candidates,
  as for the fog's single family); a family without ``auto`` candidates is fitted at its defaults.
* **Views** (:func:`case_data`): the *score view* at the claim resolution carries the adaptive
  two-half references; the *fit view* at ``fit_res`` carries the training ground truth. Fits
  run on the fit view (its folds are the score view's: folds depend on the light directions
  only) and the fitted parameters of each fold are rendered at the claim resolution and scored
  there (:func:`fit_case_model`). Parameters are physical (mm, unitless), so they carry over;
  the sensitivity experiment measures what fitting at the lower resolution costs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["case_scene", "study_lights", "families", "Family", "case_data", "fit_case_model",
           "heldout_images", "oracle_fit", "sub_scorer", "scene_resolution"]


def scene_resolution(preset_res, short: int) -> tuple[int, int]:
    """(width, height) with the shorter side ``short`` and the preset's aspect."""
    w, h = (int(x) for x in preset_res)
    f = short / min(w, h)
    return max(8, int(round(w * f))), max(8, int(round(h * f)))


def study_lights(sc):
    """The case's lights: the preset ring (plus an up-axis ring when it misses a direction class)
    and a light above (see the module docstring)."""
    from ..fit.scoring import DIRECTIONS, direction_class, light_angles

    lights = list(sc.lights)
    centre = np.asarray(sc.mesh.bounding_sphere[0], float)
    up = np.asarray(sc.camera.up, float)
    up /= np.linalg.norm(up)
    first = lights[0]
    dist = (float(np.linalg.norm(np.asarray(first.position, float) - centre))
            if first.type != "directional" else 1.0)
    classes = {direction_class(a) for a in light_angles(sc, [lt.name for lt in lights])}
    if sc.kind != "fog" and not set(DIRECTIONS) <= classes:
        view = np.asarray(sc.camera.origin, float) - centre
        view -= up * (view @ up)
        e1 = view / np.linalg.norm(view)
        e2 = np.cross(up, e1)
        elev = math.radians(25.0)
        for i in range(8):
            phi = 2 * math.pi * i / 8
            d = math.cos(elev) * (math.cos(phi) * e1 + math.sin(phi) * e2) + math.sin(elev) * up
            lights.append(_towards(first, f"yring{i}", centre, d, dist))
    lights.append(_towards(first, "above", centre, up, dist))
    return sc.with_lights(lights, heldout=[])


def _towards(template, name, centre, d, dist):
    """A light like ``template`` placed in direction ``d`` from ``centre`` (aimed at it)."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    kw = {"name": name}
    if template.type in ("point", "spot"):
        kw["position"] = tuple(float(x) for x in centre + dist * d)
    if template.type in ("spot", "directional"):
        kw["direction"] = tuple(float(x) for x in -d)
    return replace(template, **kw)


def case_scene(scene: str, material: str, res: int):
    """The case's scene at the claim resolution (shorter side ``res``) with its study lights.
    A dielectric case is the ``marble_dielectric`` preset (a sphere behind a rough dielectric
    boundary under a ring of directional lights) with its material replaced."""
    from ..materials import preset
    from ..scene import load_scene

    sc = load_scene(scene)
    if material and sc.kind != "fog" and material != sc.material.name:
        sc = sc.with_material(preset(material))
    sc = sc.with_resolution(*scene_resolution(sc.resolution, res))
    return study_lights(sc)


@dataclass(frozen=True)
class Family:
    """A model family: its registry name and the candidates the study fits."""

    name: str
    candidates: tuple  # of registry Candidate


def families(scene_kind: str, per_family: int | None = 1, only=None, min_total: int = 3) -> list[Family]:
    """Every registered model for ``scene_kind`` (or those named in ``only``), cheapest first,
    with its study candidates; when ``per_family`` leaves fewer than ``min_total`` candidates in
    all (a scene kind with one family, e.g. fog), every family keeps its whole quick list."""
    from ..render.registry import MODELS, Candidate, candidate_specs

    quick = candidate_specs(scene_kind, quick=True)
    out = []
    specs = [m for m in MODELS.values() if m.scene_kind == scene_kind and (only is None or m.name in only)]
    for spec in sorted(specs, key=lambda m: m.cost):
        cands = [c for c in quick if c.model == spec.name]
        if not spec.candidates:
            cands = [Candidate(spec.name, spec.name)]
        elif not cands:  # only non-quick candidates: its cheapest
            cands = [c for c in candidate_specs(scene_kind) if c.model == spec.name][:1]
        out.append(Family(spec.name, tuple(cands)))
    if per_family is not None and sum(min(len(f.candidates), per_family) for f in out) >= min_total:
        out = [Family(f.name, f.candidates[:per_family]) for f in out]
    return out


def case_data(sc, passes, fit_cfg, score_cfg, fit_res: int):
    """(fit view data, score view data) for the case (one object when the resolutions agree).

    ``fit_cfg`` renders the training truth (its references are a minimal 2-pass pair that is not
    used); ``score_cfg`` the score view's first references (then refined adaptively)."""
    from ..fit.fitting import prepare_data

    score = prepare_data(sc, passes, score_cfg)
    if tuple(scene_resolution(sc.resolution, fit_res)) == tuple(sc.resolution):
        return score, score
    small = sc.with_resolution(*scene_resolution(sc.resolution, fit_res))
    fit = prepare_data(small, passes, fit_cfg)
    # the fit view may train on more lights (FitConfig.train_directions), never hold out others
    if len(fit.folds) != len(score.folds) or any(
            fh != sh or not set(st) <= set(ft)
            for (ft, fh), (st, sh) in zip(fit.folds, score.folds, strict=True)):
        raise AssertionError("folds: the fit and score views disagree (folds depend on the lights).")
    return replace(fit, prior=score.prior), score


def heldout_images(model, fold_params, folds, sd) -> np.ndarray:
    """[lights, H, W, 3] the score view's images of ``sd``'s scored lights, each rendered with the
    parameters of the fold (``folds``' (train, held) pairs, ``fold_params`` in order) that held
    it out."""
    from ..fit import fitting

    return fitting.heldout_images(model, fold_params, folds, sd.inputs, sd.scorer.lights,
                                  sd.scorer.r1.shape)


def fit_case_model(model, fd, sd, cfg, desc: str):
    """``model`` fitted on every fold of the fit view and scored on the score view (a
    :class:`~difftrans.fit.fitting.ModelFit` whose images, scores and forward time are the score
    view's)."""
    from ..fit.fitting import fit_model, forward_ms

    f = fit_model(model, fd, cfg, desc=desc, final=False, score=fd is sd)
    if fd is sd:
        return f
    imgs = heldout_images(model, f.fold_params, fd.folds, sd)
    return replace(f, heldout_images=imgs, scores=sd.scorer.score(imgs),
                   forward_ms=forward_ms(model, f.fold_params[0], sd.inputs))


def sub_scorer(scorer, names):
    """The scorer restricted to the lights ``names`` (their references, classes and angles)."""
    return scorer.restrict(names)


def oracle_fit(model, fd, sd, cfg, desc: str, cv=None):
    """The oracle: ``model`` fitted on each scored light by itself (its own training halves) and
    scored on that light — the capacity of the family, without the demand that one parameter set
    serve every light. Each light's data is :meth:`~difftrans.fit.fitting.FitData.subset`; its
    starts are the model's own, its parent's oracle fit (nesting), and, given the cross-validated
    fit ``cv`` (a :class:`~difftrans.fit.fitting.ModelFit` on ``fd``'s folds), the parameters of
    the fold that held the light out, so the oracle never starts worse than cross-validation did.

    Returns:
        (Scores on the score view, seconds).
    """
    from ..fit.fitting import fit_model, render_named

    t0 = time.perf_counter()
    imgs = np.zeros(sd.scorer.r1.shape, np.float32)
    for n in fd.fit_lights:
        one = fd.subset((n,))
        extra = ()
        if cv is not None:
            fold = next(f for f, (_, held) in enumerate(fd.folds) if n in held)
            extra = (cv.fold_params[fold],)
        f = fit_model(model, one, cfg, desc=f"{desc} oracle {n}", final=False, starts=[extra])
        imgs[sd.scorer.lights.index(n)] = render_named(model, f.fold_params[0], sd.inputs, (n,))[0]
    return sd.scorer.score(imgs), time.perf_counter() - t0
