"""The input-ceiling regressor: it recovers a known per-pixel function of its features on held-out
lights (synthetic data), and the object features agree with an independent NumPy computation."""

from __future__ import annotations

import numpy as np
import pytest

from difftrans.study import ceiling as C


def _synthetic(n_lights=5, h=24, w=24, seed=0):
    """Features with a known shading function: L_c = Σ_k f_kc(g) R_kc / π."""
    rng = np.random.default_rng(seed)
    g = rng.uniform(-1, 1, (n_lights, h, w, 3)).astype(np.float32)
    # light-dependent bases (a light's irradiance and a "blurred" version), RGB
    scale = rng.uniform(0.5, 2.0, (n_lights, 1, 1, 1, 1))
    r = (scale * rng.uniform(0.2, 1.0, (n_lights, h, w, 2, 3))).astype(np.float32)
    f0 = 0.5 + 0.4 * np.tanh(2.0 * g[..., 0] * g[..., 1])                     # [L, H, W]
    f1 = 1.0 / (1.0 + np.exp(-3.0 * g[..., 2]))
    tint = np.array([1.0, 0.6, 0.3], np.float32)
    target = (f0[..., None] * r[..., 0, :] + (f1[..., None] * tint) * r[..., 1, :]) / np.pi
    feats = C.Features(bases=r, geometry=g, names=(("a", "b"), ("g0", "g1", "g2")),
                       mask=np.ones((h, w), np.float32))
    return feats, target.astype(np.float32)


def test_regressor_recovers_a_known_function_on_held_out_lights():
    feats, target = _synthetic()
    train, held = [0, 1, 2, 3], [4]
    cfg = C.RegressorConfig(steps=800, pixels=4000, hidden=32)
    params, stats, losses, _ = C.fit_regressor(feats, target[train], np.ones((24, 24)), train,
                                            exposure=1.0 / float(np.percentile(target, 99)), cfg=cfg)
    assert losses[-1] < 0.05 * losses[0]
    pred = C.predict(params, stats, feats, held)
    rel = np.sqrt(np.mean((pred - target[held]) ** 2)) / np.sqrt(np.mean(target[held] ** 2))
    assert rel < 0.05, rel
    # a regressor that ignores the geometry (constant coefficients) is far worse: the test can fail
    flat = C.Features(feats.bases, np.zeros_like(feats.geometry), feats.names, feats.mask)
    p2, s2, _, _ = C.fit_regressor(flat, target[train], np.ones((24, 24)), train,
                                exposure=1.0 / float(np.percentile(target, 99)), cfg=cfg)
    rel2 = np.sqrt(np.mean((C.predict(p2, s2, flat, held) - target[held]) ** 2)) / np.sqrt(
        np.mean(target[held] ** 2))
    assert rel2 > 3 * rel


def test_cross_validated_images_score_each_light_by_its_fold():
    feats, target = _synthetic(n_lights=4)
    names = ["l0", "l1", "l2", "l3"]
    folds = ((("l1", "l2", "l3"), ("l0",)), (("l0", "l2", "l3"), ("l1",)),
             (("l0", "l1", "l3"), ("l2",)), (("l0", "l1", "l2"), ("l3",)))
    imgs, secs = C.cross_validated_images(feats, names, target, np.ones((24, 24)), 1.0 / float(target.max()),
                                          folds, feats, names, C.RegressorConfig(steps=300, pixels=3000))
    assert imgs.shape == target.shape and secs > 0
    rel = np.sqrt(np.mean((imgs - target) ** 2)) / np.sqrt(np.mean(target ** 2))
    assert rel < 0.15, rel


def test_stacked_trick_starts_the_regressor_at_that_trick_and_folds_see_their_own_images():
    """A stacked "trick" that already draws the target: before training moves (a vanishing step)
    the regressor's held-out images equal the trick's (its coefficient starts at π, every other
    basis near 0); each fold is handed the images of its own fold index; without stacking the
    same start is far off."""
    feats, target = _synthetic(n_lights=4)
    names = ["l0", "l1", "l2", "l3"]
    folds = ((("l1", "l2", "l3"), ("l0",)), (("l0", "l2", "l3"), ("l1",)),
             (("l0", "l1", "l3"), ("l2",)), (("l0", "l1", "l2"), ("l3",)))
    seen = []

    def render(i, view):
        seen.append((i, view))
        return target * (1.0 + 0.01 * i)  # fold i's "fitted" images (all lights of the view)

    trick = C.Stacked("perfect", render)
    cfg = C.RegressorConfig(steps=1, lr=1e-7, pixels=3000)
    exposure = 1.0 / float(target.max())
    imgs, _ = C.cross_validated_images(feats, names, target, np.ones((24, 24)), exposure, folds, feats,
                                       names, cfg, (trick,))
    assert sorted(seen) == sorted((i, v) for i in range(4) for v in ("fit", "score"))
    for i in range(4):  # light i is held out by fold i: drawn with fold i's images
        # the other bases start at softplus(−8) ≈ 3e-4 of theirs: well under 1 %
        np.testing.assert_allclose(imgs[i], target[i] * (1.0 + 0.01 * i), rtol=1e-2, atol=1e-5)
    plain, _ = C.cross_validated_images(feats, names, target, np.ones((24, 24)), exposure, folds, feats,
                                        names, cfg)
    assert np.abs(plain - target).mean() > 10 * np.abs(imgs - target * 1.0).mean() / 1.02
    more = C.with_bases(feats, target[..., None, :], ["perfect"])
    assert more.bases.shape[-2] == feats.bases.shape[-2] + 1 and more.names[0][-1] == "perfect"
    assert more.inputs().shape[-1] == feats.inputs().shape[-1] + 1


@pytest.mark.slow
def test_object_features_match_numpy(tiny_scene):
    from difftrans.passes import PassOptions, build_inputs
    from difftrans.render.model import prior_from_scene

    sc = tiny_scene("skin_sphere", res=(16, 16), n_lights=2)
    inputs = build_inputs(sc, C.CEILING_PASSES, PassOptions(shadow_resolution=64, uv_resolution=32))
    f = C.object_features(inputs, prior_from_scene(sc))
    n_bases = 2 + len(C.UV_SIGMAS_MM) + len(C.SCREEN_SIGMAS_MM)
    assert f.bases.shape == (2, 16, 16, n_bases, 3) and f.geometry.shape == (2, 16, 16, 8)
    assert np.isfinite(f.bases).all() and np.isfinite(f.geometry).all() and np.isfinite(f.inputs()).all()
    s = inputs.buffers.screen
    m = np.asarray(s.mask) > 0
    p, n = np.asarray(s.position)[m], np.asarray(s.normal)[m]
    for i, lt in enumerate(sc.lights):
        d = np.asarray(lt.position) - p
        dist = np.linalg.norm(d, axis=-1)
        nl = np.sum(n * d, -1) / dist
        np.testing.assert_allclose(f.geometry[i][m][:, 0], nl, atol=1e-4)                 # n·l
        np.testing.assert_allclose(f.bases[i][m][:, 0, 0], lt.intensity[0] / dist**2, rtol=1e-4)  # E
        # the lit basis is E·max(n·l, 0)·V with V in [0, 1]
        lit = f.bases[i][m][:, 1, 0]
        assert np.all(lit <= f.bases[i][m][:, 0, 0] * np.maximum(nl, 0) + 1e-6) and np.all(lit >= 0)
    # blurring spreads light onto the unlit side: the widest blur is nonzero where n·l < 0
    back = f.geometry[0][..., 0] < -0.2
    if back.any():
        assert f.bases[0][back][:, 2 + len(C.UV_SIGMAS_MM) - 1, 0].max() > 0


def test_inner_validation_stops_before_the_regressor_overfits():
    """Training lights whose target has a light-specific pattern that held-out lights lack (noise
    tied to each training light): the inner validation keeps an early checkpoint, and the held-out
    error is lower than the fully trained regressor's; ``chosen`` reports each fold's checkpoint."""
    feats, target = _synthetic(n_lights=6, seed=3)
    rng = np.random.default_rng(7)
    noisy = target * np.exp(rng.normal(0, 0.6, target.shape[:3] + (1,))).astype(np.float32)
    names = [f"l{i}" for i in range(6)]
    folds = tuple((tuple(n for n in names if n not in held), held) for held in (("l0", "l3"), ("l1", "l4"),
                                                                               ("l2", "l5")))
    ex = 1.0 / float(target.max())
    # few features for many free parameters: a regressor that memorises the noise
    cfg = C.RegressorConfig(steps=600, pixels=3000, hidden=48, lr=2e-2)
    chosen = []
    early, _ = C.cross_validated_images(feats, names, noisy, np.ones((24, 24)), ex, folds, feats, names,
                                        cfg, chosen=chosen)
    late, _ = C.cross_validated_images(feats, names, noisy, np.ones((24, 24)), ex, folds, feats, names,
                                       C.RegressorConfig(steps=600, pixels=3000, hidden=48, lr=2e-2,
                                                         inner=False))
    assert len(chosen) == 3 and all(0 <= k <= cfg.checkpoints for k in chosen)

    def err(x):
        return float(np.sqrt(np.mean((np.log1p(x / target.max()) - np.log1p(target / target.max())) ** 2)))

    assert min(chosen) < cfg.checkpoints  # it did stop early somewhere
    assert err(early) < 0.8 * err(late), (err(early), err(late), chosen)  # measured: 0.068 vs 0.130


def _reflectance_case(n_lights=5, h=24, w=24, seed=1):
    """L_c = E_c·f_c(g)/π with E the first basis (a light's irradiance) and a known f."""
    feats, _ = _synthetic(n_lights, h, w, seed)
    g = feats.geometry
    f = (0.5 + 0.4 * np.tanh(2.0 * g[..., 0] * g[..., 1]))[..., None] * np.array([1.0, 0.6, 0.3])
    f = f + 0.2 * (g[..., 2:3] > 0)  # a step: what trees draw and a smooth MLP does not
    return feats, (feats.bases[..., 0, :] * f / np.pi).astype(np.float32)


def test_trees_recover_a_known_reflectance_on_held_out_lights_and_scale_with_the_light():
    feats, target = _reflectance_case()
    names = [f"l{i}" for i in range(5)]
    folds = ((tuple(names[:4]), (names[4],)),)
    cfg = C.TreesConfig(max_iter=100, pixels=2000)
    chosen = []
    imgs, secs = C.trees_cross_validated_images(feats, names, target, np.ones((24, 24)),
                                                1.0 / float(target.max()), folds, feats, names, cfg, chosen)
    held = target[4]
    rel = np.sqrt(np.mean((imgs[4] - held) ** 2)) / np.sqrt(np.mean(held**2))
    assert rel < 0.1, rel
    assert secs > 0 and len(chosen) == 1 and 10 <= chosen[0] <= 100
    # without the geometry the trees cannot know f: far worse (the test can fail)
    flat = C.Features(feats.bases, np.zeros_like(feats.geometry), feats.names, feats.mask)
    imgs2, _ = C.trees_cross_validated_images(flat, names, target, np.ones((24, 24)),
                                              1.0 / float(target.max()), folds, flat, names, cfg)
    assert np.sqrt(np.mean((imgs2[4] - held) ** 2)) / np.sqrt(np.mean(held**2)) > 2 * rel
    # the held-out light three times as bright: three times the image (the trees see ratios)
    bright = C.Features(feats.bases * np.where(np.arange(5) == 4, 3.0, 1.0)[:, None, None, None, None],
                        feats.geometry, feats.names, feats.mask)
    imgs3, _ = C.trees_cross_validated_images(feats, names, target, np.ones((24, 24)),
                                              1.0 / float(target.max()), folds, bright, names, cfg)
    np.testing.assert_allclose(imgs3[4], 3.0 * imgs[4], rtol=1e-4, atol=1e-7)
