"""Fitting on real (tiny) Mitsuba ground truth, the fit report, restarts, and bad input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from difftrans.fit import FitConfig, fit_scene, write_outputs
from difftrans.fit.losses import image_loss, residuals
from difftrans.passes import PassOptions
from difftrans.scene import scene_from_dict

OPTS = PassOptions(shadow_resolution=128, uv_resolution=64)
#: these tests exercise the scene's split and fixed-spp references (cross-validation and adaptive
#: references: tests/fit/test_cross_validation.py)
SPLIT = {"folds": 0, "adaptive": False}
REPORT_KEYS = {"model", "scene", "train_lights", "heldout_lights", "per_light", "delta_e00_mean",
               "jnd_share", "flip_mean", "rmse", "look_score", "lambert", "noise_floor",
               "fit_seconds", "forward_ms", "n_params"}


@pytest.fixture(scope="module")
def small_sphere():
    from difftrans.scene import load_scene

    sc = load_scene("skin_sphere", resolution=(32, 32))
    lights = sc.lights[:6]  # front, sides, back; ring2 held out
    return sc.with_lights(lights, heldout=["ring2"])


@pytest.fixture(scope="module")
def wrap_outcome(small_sphere):
    cfg = FitConfig(**SPLIT, spp=32, score_spp=512, steps=120, passes=OPTS)
    return fit_scene(small_sphere, "wrap", cfg)


def test_wrap_beats_lambert_on_heldout_lights(wrap_outcome):
    wrap = wrap_outcome.fit.heldout_mean["delta_e00_mean"]
    lam = wrap_outcome.lambert.heldout_mean["delta_e00_mean"]
    assert wrap < 0.8 * lam, (wrap, lam)
    assert wrap_outcome.fit.heldout_mean["flip_mean"] < wrap_outcome.lambert.heldout_mean["flip_mean"]


def test_report_files_and_keys(wrap_outcome, tmp_path):
    paths = write_outputs(wrap_outcome, str(tmp_path / "fit"))
    doc = json.loads(open(paths["json"]).read())
    assert REPORT_KEYS <= set(doc)
    assert doc["heldout_lights"] == ["ring2"] and "ring2" not in doc["train_lights"]
    assert doc["per_light"][0]["light"] == "ring2"
    assert 0.0 < doc["look_score"] <= 1.0
    assert doc["noise_floor"]["delta_e00_mean"] > 0
    params = json.loads(open(paths["params"]).read())
    assert params["format"] == "difftrans-params" and params["model"] == "wrap"
    assert set(params["params"]) == {"wrap.albedo", "wrap.wrap"}
    md = open(paths["report"]).read()
    assert "held-out" in md and "heldout_ring2.png" in md
    for f in ("heldout_ring2.png", "loss_curve.png", "report.md", "report.json", "params.json"):
        assert os.path.getsize(tmp_path / "fit" / f) > 0


def test_lambert_fitted_another_way_scores_about_zero(small_sphere):
    """Lambert fitted as the model (L-BFGS) against the baseline (the default optimiser): the two
    optima agree, so the look score is ~0; a baseline fitted badly or scored against another
    reference would move it."""
    cfg = FitConfig(**SPLIT, spp=32, score_spp=512, steps=60, optimizer="lbfgs", passes=OPTS)
    out = fit_scene(small_sphere, "lambert", cfg)
    from difftrans.fit.report import report_document

    assert out.fit is not out.lambert and out.fit.result.optimizer == "lbfgs"
    assert out.lambert.result.optimizer == "lm"  # the default (auto) for Lambert's 3 coordinates
    assert abs(report_document(out)["look_score"]) < 0.03


def test_lambert_baseline_does_not_depend_on_the_models_lr(small_sphere):
    base = fit_scene(small_sphere, "wrap", FitConfig(**SPLIT, spp=32, score_spp=512, steps=40, passes=OPTS))
    wild = fit_scene(small_sphere, "wrap", FitConfig(**SPLIT, spp=32, score_spp=512, steps=40, lr=1000.0,
                                                    optimizer="adam", passes=OPTS))
    np.testing.assert_allclose(wild.lambert.heldout_mean["delta_e00_mean"],
                               base.lambert.heldout_mean["delta_e00_mean"], rtol=1e-6)
    # the wild run diverges, is reported as such, and returns its best (not its last) iterate
    assert wild.fit.result.status == "diverged" and not wild.fit.result.converged
    assert wild.fit.result.best_loss <= wild.fit.result.losses.min() + 1e-12


def test_restarts_reproducible_and_finite(small_sphere):
    cfg = FitConfig(**SPLIT, spp=32, score_spp=512, steps=25, restarts=2, seed=7, passes=OPTS)
    a = fit_scene(small_sphere, "wrap", cfg).fit
    b = fit_scene(small_sphere, "wrap", cfg).fit
    assert a.restarts["count"] == 2
    np.testing.assert_allclose(a.restarts["heldout_delta_e00"], b.restarts["heldout_delta_e00"], rtol=1e-5)
    assert all(np.isfinite(a.restarts["final_losses"]))
    assert np.isfinite(a.restarts["params"]["wrap.wrap"]["std"]).all()
    c = fit_scene(small_sphere, "wrap", FitConfig(**SPLIT, spp=32, score_spp=512, steps=25, restarts=2, seed=8,
                                                  passes=OPTS)).fit
    # another seed draws other starts, and the converged fits reach the same optimum from them
    starts_a = a.result.extra["starts"]["start_losses"]
    starts_c = c.result.extra["starts"]["start_losses"]
    assert not np.allclose(starts_a, starts_c)
    np.testing.assert_allclose(a.restarts["final_losses"], c.restarts["final_losses"], rtol=1e-3)


def test_image_loss_against_hand_computed_values():
    """Values worked out by hand: one light, a 1×2 image, weights (1, 0.5), exposure 2."""
    pred = np.zeros((1, 1, 2, 3), np.float32)
    tgt = np.zeros((1, 1, 2, 3), np.float32)
    pred[0, 0, 0] = (0.5, 0.0, 0.0)      # exposed: 1.0 vs 0
    tgt[0, 0, 1] = (0.0, 1.5, 0.0)       # exposed: 0 vs 3.0, half weight
    w = np.array([[1.0, 0.5]], np.float32)
    norm = (1.0 + 0.5) * 1 * 3           # Σ weights × lights × channels
    # l2: squared differences of the exposed values
    assert np.isclose(float(image_loss(pred, tgt, w, "l2", 2.0)), (1.0**2 + 0.5 * 3.0**2) / norm, rtol=1e-6)
    # log: log(1 + x) of the exposed values
    want = (np.log(2.0) ** 2 + 0.5 * np.log(4.0) ** 2) / norm
    assert np.isclose(float(image_loss(pred, tgt, w, "log", 2.0)), want, rtol=1e-6)
    # srgb: (x + 1e-3)^(1/2.2) - 1e-3^(1/2.2), a gamma curve with a finite slope at 0
    g = lambda x: (x + 1e-3) ** (1 / 2.2) - 1e-3 ** (1 / 2.2)  # noqa: E731
    want = (g(1.0) ** 2 + 0.5 * g(3.0) ** 2) / norm
    assert np.isclose(float(image_loss(pred, tgt, w, "srgb", 2.0)), want, rtol=1e-5)
    # the residual vector's mean square is the loss, and the flip loss of an image with itself is 0
    r = np.asarray(residuals(pred, tgt, w, "l2", 2.0))
    assert np.isclose((r**2).sum() / norm, float(image_loss(pred, tgt, w, "l2", 2.0)), rtol=1e-6)
    assert float(image_loss(pred, pred, w, "flip", 2.0)) == 0.0


# ---- bad input -------------------------------------------------------------------------------

def _spec(**over):
    spec = {"mesh": {"shape": "sphere", "radius": 5.0, "subdivisions": 3},
            "material": {"preset": "skin1"},
            "camera": {"origin": [0, 0, 40], "fov": 30, "resolution": [16, 16]},
            "light_sets": [{"pattern": "ring", "count": 4, "radius": 40, "intensity": 2000}]}
    spec.update(over)
    return spec


def test_unknown_model(small_sphere):
    with pytest.raises(ValueError, match="unknown model 'gauss'"):
        fit_scene(small_sphere, "gauss", FitConfig(**SPLIT, passes=OPTS))


def test_steps_zero(small_sphere):
    with pytest.raises(ValueError, match="steps"):
        fit_scene(small_sphere, "wrap", FitConfig(**SPLIT, steps=0, passes=OPTS))


def test_no_heldout_light_left():
    sc = scene_from_dict(_spec(split={"heldout": []}))
    with pytest.raises(ValueError, match="no held-out light"):
        fit_scene(sc, "wrap", FitConfig(**SPLIT, spp=4, score_spp=8, passes=OPTS))


def test_empty_mask():
    sc = scene_from_dict(_spec(camera={"origin": [0, 0, 40], "target": [0, 0, 80], "fov": 30,
                                       "resolution": [16, 16]}))
    with pytest.raises(ValueError, match="mask"):
        fit_scene(sc, "wrap", FitConfig(**SPLIT, spp=4, score_spp=8, passes=OPTS))


def test_black_ground_truth():
    sc = scene_from_dict(_spec(light_sets=[{"pattern": "ring", "count": 4, "radius": 40, "intensity": 0.0}]))
    with pytest.raises(ValueError, match="black"):
        fit_scene(sc, "wrap", FitConfig(**SPLIT, spp=4, score_spp=8, passes=OPTS))


def test_interrupted_fit_leaves_no_params_json(wrap_outcome, tmp_path, monkeypatch):
    import difftrans.fit.report as report

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "_markdown", boom)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(wrap_outcome, str(tmp_path / "out"))
    assert not (tmp_path / "out" / "params.json").exists()
    # every document is built before the first write, so nothing at all was written
    assert not (tmp_path / "out").exists()
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")]


def test_cli_fit_and_unknown_model(tmp_path, capsys):
    from difftrans.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["fit", "skin_sphere", "--model", "nope", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    assert not (tmp_path / "x" / "params.json").exists()
    main(["fit", "skin_sphere", "--model", "wrap", "--res", "24", "24", "--spp", "16", "--score-spp", "64",
          "--steps", "20", "--shadow-res", "64", "--uv-res", "32", "--out", str(tmp_path / "cli")])
    out = capsys.readouterr().out
    assert "report:" in out and (tmp_path / "cli" / "params.json").exists()
