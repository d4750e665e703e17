"""Every light held out once: folds by direction, fits that reuse one compiled step, scores per
light and direction class with intervals, adaptive references that stop with a stated reason,
aligned coverage and the measured thickness range."""

from __future__ import annotations

import math

import numpy as np
import pytest

from difftrans.fit import FitConfig, fit_scene
from difftrans.fit.fitting import prepare_data, refine_references
from difftrans.fit.folds import make_folds
from difftrans.fit.report import report_document
from difftrans.fit.scoring import direction_class, light_angles
from difftrans.passes import PassOptions, build_coverage
from tests.scenes import tiny

OPTS = PassOptions(shadow_resolution=64, uv_resolution=32)


def test_folds_spread_each_fold_over_directions():
    names = [f"ring{i}" for i in range(8)]
    angles = [0, 45, 90, 135, 180, 135, 90, 45]
    folds = make_folds(names, angles, 4)
    held = [h for _, h in folds]
    assert sorted(n for h in held for n in h) == sorted(names)  # every light held out once
    for train, h in folds:
        assert set(train).isdisjoint(h) and len(train) + len(h) == 8
    by_fold = [sorted(angles[names.index(n)] for n in h) for h in held]
    assert [0, 180] in by_fold and by_fold.count([45, 135]) == 2 and [90, 90] in by_fold
    loo = make_folds(names, angles, 8)
    assert all(len(h) == 1 for _, h in loo)
    with pytest.raises(ValueError, match="folds"):
        make_folds(names[:1], angles[:1], 2)


@pytest.mark.parametrize("angle,cls", [(0, "front"), (59.9, "front"), (90, "side"), (130, "grazing"),
                                       (170, "back")])
def test_direction_classes(angle, cls):
    assert direction_class(angle) == cls


def test_light_angles_of_a_ring_around_the_camera_axis():
    sc = tiny("skin_sphere", (16, 16))
    ang = light_angles(sc, [lt.name for lt in sc.lights])
    assert ang[0] < 30  # ring0 is on the camera side
    assert ang.max() > 150  # and the ring goes behind the object


@pytest.fixture(scope="module")
def cv_outcome():
    sc = tiny("skin_sphere", (16, 16), n_lights=4)
    cfg = FitConfig(spp=16, score_spp=128, min_score_spp=32, steps=30, folds=2, passes=OPTS, pass_spp=16)
    return sc, cfg, fit_scene(sc, "wrap", cfg)


def test_every_light_is_scored_once_by_the_fold_that_held_it_out(cv_outcome):
    sc, cfg, out = cv_outcome
    data, f = out.data, out.fit
    assert set(data.heldout) == {lt.name for lt in sc.lights} and len(data.folds) == 2
    from difftrans.fit.fitting import render_named

    for (_, held), params in zip(data.folds, f.fold_params, strict=True):
        img = render_named(f.model, params, data.inputs, held)
        for name, im in zip(held, img, strict=True):
            np.testing.assert_allclose(f.heldout_images[data.heldout.index(name)], im, rtol=1e-6)
    # the exported parameters come from a final fit on every light, not from a fold
    assert f.params is not None
    assert not all(np.allclose(f.params["wrap"].wrap, p["wrap"].wrap) for p in f.fold_params)
    # the folds and the final fit reuse one compiled step (same shapes: held-out lights weigh 0):
    # at most the first fold traces it
    assert f.fold_results[0].compiles <= 1
    assert all(r.compiles == 0 for r in f.fold_results[1:]) and f.result.compiles == 0


def test_report_has_debiased_scores_ceiling_and_directions(cv_outcome):
    _, cfg, out = cv_outcome
    doc = report_document(out)
    sc = doc["scores"]
    for key in ("look", "debiased_lab", "plain_de00"):
        iv = sc[key]
        assert iv["low"] <= iv["estimate"] <= iv["high"], key
        assert set(iv["per_light"]) == set(doc["heldout_lights"])
        assert set(iv["per_direction"]) <= {"front", "side", "grazing", "back"}
    assert math.isclose(doc["look_score"], sc["look"]["estimate"])
    assert 0.0 < doc["ceiling"]["debiased"]["value"] <= 1.0
    for r in doc["per_light"]:
        assert r["stopped"] in ("rule", "cap", "spread")
        assert 32 <= r["score_spp"] <= cfg.score_spp
    assert doc["reference"]["truth"]["integrator"]["type"] == "volpathmis"


def test_adaptive_references_stop_for_a_reason(cv_outcome):
    _, cfg, out = cv_outcome
    data = out.data
    # a target every interval already meets: the first round is enough
    loose = refine_references(data, [out.fit], out.lambert, FitConfig(**{**_kw(cfg), "target": 10.0}))
    assert set(loose.scorer.stopped) == {"rule"} and (loose.scorer.spp == 32).all()
    # a target nothing meets: every light runs to the cap or stops once its interval stops shrinking
    tight = refine_references(data, [out.fit], out.lambert, FitConfig(**{**_kw(cfg), "target": 1e-6}))
    for spp, why in zip(tight.scorer.spp, tight.scorer.stopped, strict=True):
        assert (why == "cap" and spp == cfg.score_spp) or (why == "spread" and spp >= 64)


def _kw(cfg):
    from dataclasses import asdict

    d = asdict(cfg)
    d["passes"] = cfg.passes
    return d


def test_coverage_is_the_films_box_filter():
    """The k×k coverage of a sphere's silhouette pixels against a fine NumPy ray–sphere estimate."""
    sc = tiny("skin_sphere", (16, 16))
    cov = build_coverage(sc, 4)
    fine = _sphere_coverage(sc, 32)
    # 4×4 sub-samples: coverage in steps of 1/16, and the mesh's facets lie inside the true sphere
    assert np.abs(cov - fine).max() < 0.15
    assert np.abs(cov - fine).mean() < 0.01
    edge = (fine > 0.05) & (fine < 0.95)
    assert edge.sum() > 8 and np.allclose(cov[fine > 0.999], 1.0)


def _sphere_coverage(sc, k):
    w, h = sc.resolution
    cam = np.asarray(sc.camera.origin, float)
    tgt = np.asarray(sc.camera.target, float)
    fwd = (tgt - cam) / np.linalg.norm(tgt - cam)
    right = np.cross(fwd, np.asarray(sc.camera.up, float))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    t = math.tan(math.radians(sc.camera.fov) / 2)
    xs = ((np.arange(w * k) + 0.5) / (w * k) * 2 - 1) * t
    ys = (1 - (np.arange(h * k) + 0.5) / (h * k) * 2) * t * h / w
    X, Y = np.meshgrid(xs, ys)
    d = fwd + X[..., None] * right + Y[..., None] * up
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    c, r = sc.mesh.bounding_sphere
    oc = cam - np.asarray(c)
    b = d @ oc
    hit = (b * b - (oc @ oc - r * r)) > 0
    return hit.reshape(h, k, w, k).mean(axis=(1, 3))


def test_thickness_range_is_measured_from_the_light_maps():
    sc = tiny("ear_slab", (16, 16))
    data = prepare_data(sc, {"depth_map"}, FitConfig(spp=4, score_spp=8, min_score_spp=8, folds=2,
                                                     adaptive=False, passes=OPTS, pass_spp=4))
    r = sc.mesh.bounding_sphere[1]
    assert data.prior.thickness_scale < 0.5 * r < 2 * r
    from difftrans.render.registry import make_model

    assert make_model("depthmap", data.prior).terms[1].options["t_max"] == data.prior.thickness_scale


def test_training_directions_spread_over_the_sphere_with_the_scenes_irradiance():
    from difftrans.fit.fitting import training_directions

    sc = tiny("skin_sphere", (16, 16))
    extra = training_directions(sc, 64)
    d = np.asarray([lt.direction for lt in extra])
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-9)
    assert np.linalg.norm(d.mean(axis=0)) < 0.05  # evenly spread: no net direction
    # every direction has a neighbour within ~2 lattice spacings, none is repeated
    cos = d @ d.T
    np.fill_diagonal(cos, -1.0)
    nearest = np.degrees(np.arccos(np.clip(cos.max(axis=1), -1.0, 1.0)))
    assert nearest.min() > 5.0 and nearest.max() < 2.0 * np.degrees(np.sqrt(4.0 * np.pi / 64))
    assert all(lt.type == "directional" and lt.name.startswith("train_dir") for lt in extra)
    assert len({lt.name for lt in extra}) == 64 and training_directions(sc, 0) == ()


def test_training_directions_train_every_fold_and_are_never_scored():
    sc = tiny("skin_sphere", (8, 8), n_lights=3)
    cfg = FitConfig(spp=4, score_spp=8, min_score_spp=8, folds=3, adaptive=False, passes=OPTS,
                    pass_spp=2, train_directions=4, train_directions_spp=2)
    data = prepare_data(sc, {"shadow_map"}, cfg)
    extra = tuple(f"train_dir{i:02d}" for i in range(4))
    own = tuple(lt.name for lt in sc.lights)
    assert data.fit_lights == own + extra and data.targets.shape[0] == 7
    assert set(data.heldout) == set(own)
    for train, held in data.folds:
        assert set(extra) <= set(train) and not set(extra) & set(held)
    assert data.train_spp == 2  # the minimum: the directions render at their own (lower) spp
    with pytest.raises(ValueError, match="train_directions"):
        FitConfig(train_directions=-1).validate()


@pytest.mark.parametrize("adaptive", [False, True])
def test_score_spp_below_two_default_passes_is_rendered_as_asked(adaptive):
    """Issue 28: at 8² the default pass is 256 spp; --score-spp 64 used to become two of them
    (512). The scoring references now hold 64 spp per light, fixed or as the adaptive cap."""
    from difftrans.fit.fitting import scoring_pass_spp
    from difftrans.truth.settings import default_pass_spp

    sc = tiny("skin_sphere", (8, 8), n_lights=3)
    assert default_pass_spp(sc) == 256
    cfg = FitConfig(spp=4, score_spp=64, min_score_spp=64, folds=3, adaptive=adaptive, passes=OPTS,
                    pass_spp=None)
    assert scoring_pass_spp(sc, cfg) == 32
    assert scoring_pass_spp(sc, FitConfig(score_spp=4096)) == 256  # the default cap: unchanged
    data = prepare_data(sc, {"shadow_map"}, cfg)
    assert np.asarray(data.scorer.spp).tolist() == [64, 64, 64]
