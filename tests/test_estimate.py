"""difftrans.estimate on synthetic images with a known truth and independent noise in two
references: debiasing, bootstrap coverage, paired selection, ceilings, and argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from difftrans import estimate as E
from difftrans import metrics as M


def shaded(h=64, w=64):
    """A smooth, coloured truth image ``[H, W, 3]`` (linear radiance, exposed max ≈ 0.8)."""
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    shade = 0.25 + 0.5 * xx + 0.2 * np.sin(6 * yy)
    return shade[..., None] * np.array([0.9, 0.55, 0.35])


def noise(rng, shape, kind):
    """Unit-variance noise: Gaussian, Student-t with 3 degrees of freedom (infinite kurtosis), or
    mean-one lognormal minus one (σ_log = 0.5: right-skewed, firefly-like)."""
    if kind == "gauss":
        return rng.standard_normal(shape)
    if kind == "student":
        return rng.standard_t(3, shape) / math.sqrt(3.0)
    s = 0.5
    return (np.exp(s * rng.standard_normal(shape) - s * s / 2) - 1) / math.sqrt(math.exp(s * s) - 1)


def refs(t, sigma, rng, kind="gauss"):
    """Two independent references: relative per-pixel noise of std ``sigma``."""
    return tuple(t * (1 + sigma * noise(rng, t.shape, kind)) for _ in range(2))


def lab(x, e):
    return M.linear_srgb_to_lab(np.clip(x * e, 0, 1))


def rms_de(a, b, e):
    """RMS ΔE*ab computed directly (the quantity the "lab" estimator targets)."""
    return math.sqrt(np.mean(np.sum((lab(a, e) - lab(b, e)) ** 2, axis=-1)))


# --- debiased errors ------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["gauss", "student", "lognormal"])
def test_debiased_error_converges_where_plain_is_biased(kind):
    rng = np.random.default_rng(1)
    t = shaded(96, 96)
    m = t * [1.08, 0.97, 1.0]
    errs, plains = [], []
    for sigma in (0.2, 0.1, 0.05, 0.02):
        r1, r2 = refs(t, sigma, rng, kind)
        e = E.combined_exposure(r1, r2)
        true_lab, true_rgb = rms_de(m, t, e), M.rmse(m, t)
        deb = E.debiased_error(m, r1, r2)
        assert deb.error == pytest.approx(math.sqrt(max(deb.d, 0)))
        plain = rms_de(m, (r1 + r2) / 2, e)
        errs.append(abs(deb.error - true_lab) / true_lab)
        plains.append(plain / true_lab - 1)
        # linear f: unbiased at every noise level, only sampling error
        rgb = E.debiased_error(m, r1, r2, space="rgb").error
        assert rgb == pytest.approx(true_rgb, rel=max(0.01, 0.3 * sigma)), sigma
        assert M.rmse(m, (r1 + r2) / 2) > true_rgb * (1 + 0.5 * sigma)
        # plain ΔE00 against the combined reference is biased upward too
        de_true = np.mean(M.delta_e2000_map(m, t, exposure=e))
        de_plain = np.mean(M.delta_e2000_map(m, (r1 + r2) / 2, exposure=e))
        assert de_plain > de_true * (1 + 0.3 * sigma)
    assert all(p > 3 * d for p, d in zip(plains, errs, strict=True))     # plain is far more biased ...
    assert plains[0] > 1.0 and plains[-1] > 0.02            # ... upward: +100 % at 20 % noise
    assert errs[0] < 0.12                                   # second order: ~8 % at 20 % noise
    assert errs[-1] < 0.005 and errs[-2] < 0.015            # debiased converges as noise falls


def test_debiased_rgb_converges_as_pixels_grow():
    rng = np.random.default_rng(2)
    gaps, plain = [], []
    for n in (16, 64, 256):
        t = shaded(n, n)
        m = t * [1.08, 0.97, 1.0]
        r1, r2 = refs(t, 0.2, rng)
        gaps.append(abs(E.debiased_error(m, r1, r2, space="rgb").error / M.rmse(m, t) - 1))
        plain.append(M.rmse(m, (r1 + r2) / 2) / M.rmse(m, t) - 1)
    assert gaps[-1] < 0.02 and gaps[-1] < gaps[0]
    assert min(plain) > 0.3                                 # the plain bias does not go away


def test_perfect_model():
    rng = np.random.default_rng(3)
    t = shaded(96, 96)
    r1, r2 = refs(t, 0.1, rng)
    e = E.combined_exposure(r1, r2)
    deb = E.debiased_error(t, r1, r2)
    plain = np.mean(M.delta_e2000_map(t, (r1 + r2) / 2, exposure=e))
    floor = np.mean(M.delta_e2000_map(r1, r2, exposure=e))
    assert plain == pytest.approx(floor / 2, rel=0.05)      # a perfect model scores half the floor
    assert abs(deb.d) < 0.05 * rms_de(t, (r1 + r2) / 2, e) ** 2
    assert deb.error < 0.25 * plain
    assert E.debiased_error(t, r1, r2, space="rgb").error < 0.2 * M.rmse(t, (r1 + r2) / 2)


def test_debiased_scielab():
    """Filtered noise is correlated over many pixels, so the estimate is noisier than per pixel
    (a few % here, from the cross term shared with the plain error) but not biased by the noise
    variance: a perfect model's D is a fraction of its plain squared error."""
    rng = np.random.default_rng(4)
    t = shaded(64, 64)
    m = t * [1.1, 0.95, 1.0]
    r1, r2 = refs(t, 0.1, rng)
    e = E.combined_exposure(r1, r2)
    sl = lambda x: M.scielab_lab(np.clip(x * e, 0, 1))      # noqa: E731
    true = math.sqrt(np.mean(np.sum((sl(m) - sl(t)) ** 2, -1)))
    assert E.debiased_error(m, r1, r2, space="scielab").error == pytest.approx(true, rel=0.04)
    plain_perfect = np.mean(np.sum((sl(t) - sl((r1 + r2) / 2)) ** 2, -1))
    assert abs(E.debiased_error(t, r1, r2, space="scielab").d) < 0.3 * plain_perfect


def test_exposure_is_shared_and_robust():
    rng = np.random.default_rng(5)
    t = shaded(24, 24)
    m = t * 1.05
    r1, r2 = refs(t, 0.05, rng)
    e = E.combined_exposure(r1, r2)
    assert e == M.robust_exposure_from((r1 + r2) / 2)
    np.testing.assert_array_equal(E.debiased_map(m, r1, r2), E.debiased_map(m, r1, r2, exposure=e))
    f = r1.copy()
    f[10, 10] *= 1e6                                        # a firefly in one reference
    assert E.combined_exposure(f, r2) == pytest.approx(e, rel=0.01)
    assert E.combined_exposure(r1, r2) == E.combined_exposure(r2, r1)


def test_score_maps_match_the_functions():
    rng = np.random.default_rng(6)
    t = shaded(32, 32)
    m = t * [1.05, 1.0, 0.9]
    r1, r2 = refs(t, 0.1, rng)
    mask = np.zeros((32, 32))
    mask[4:28, 2:30] = 1.0
    mask[4, 2:30] = 0.5
    e = E.combined_exposure(r1, r2, mask)
    mp = E.score_maps(m, r1, r2, mask)
    for space in E.SPACES:
        np.testing.assert_allclose(mp[f"d_{space}"], E.debiased_map(m, r1, r2, mask, space=space),
                                   rtol=1e-12, atol=1e-12)
    rc = (r1 + r2) / 2
    np.testing.assert_allclose(mp["de00"], M.delta_e2000_map(m, rc, mask, e), atol=1e-12)
    np.testing.assert_allclose(mp["scielab"], M.scielab_map(m, rc, mask, e), atol=1e-12)
    np.testing.assert_array_equal(mp["jnd"][mask > 0], (mp["de00"] < M.JND)[mask > 0])
    assert all(np.isnan(v[mask == 0]).all() for v in mp.values())
    d = E.debiased_error(m, r1, r2, mask)
    assert d.d == pytest.approx(np.nansum(mp["d_lab"] * mask) / mask.sum(), rel=1e-12)
    colours = E.reference_colours(r1, r2, mask, e)
    for k, v in E.score_maps(m, r1, r2, mask, e, refs=colours).items():  # the cached half: same maps
        np.testing.assert_array_equal(v, E.score_maps(m, r1, r2, mask, e)[k])
    with pytest.raises(ValueError, match="^refs: "):
        E.score_maps(m, r1, r2, mask, 2 * e, refs=colours)
    rm = E.reference_maps(r1, r2, mask)
    np.testing.assert_allclose(rm["floor_de00"], M.delta_e2000_map(r1, r2, mask, e), atol=1e-12)
    np.testing.assert_array_equal(rm["null_lab"], E.null_map(r1, r2, mask))


# --- tiles and resamples --------------------------------------------------------------------

def test_tile_sums_known_values():
    v = np.arange(10 * 12, dtype=float).reshape(10, 12)
    mask = np.zeros((10, 12))
    mask[:, :9] = 1.0
    mask[0, 0] = 0.5
    s = E.tile_sums(v, mask, tile=4)                        # 3 x 3 tiles, all with weight
    assert (s.n_lights, s.n_tiles, s.tile) == (1, 9, 4)
    m8 = np.pad(mask[:, :8], ((0, 0), (0, 4)))              # the last tile column empty: dropped
    s = E.tile_sums(v, m8, tile=4)
    assert s.n_tiles == 6
    np.testing.assert_array_equal(s.origins, [[0, 0], [0, 4], [4, 0], [4, 4], [8, 0], [8, 4]])
    assert s.w[0, 0] == 15.5 and s.w[0, 4] == 8.0           # the edge tiles are 2 rows tall
    assert s.wv[0, 0] == pytest.approx(np.sum((v * m8)[:4, :4]))
    assert s.mean() == pytest.approx(np.sum(v * m8) / m8.sum())
    nan_out = np.where(m8 > 0, v, np.nan)                   # NaN outside the mask is fine
    np.testing.assert_array_equal(E.tile_sums(nan_out, m8, 4).wv, s.wv)
    two = E.tile_sums(np.stack([v, 2 * v]), np.stack([m8, m8]), 4)
    np.testing.assert_allclose(two.wv[1], 2 * s.wv[0])
    with pytest.raises(ValueError, match="values: 1 non-finite values inside the mask"):
        E.tile_sums(np.where(np.arange(120).reshape(10, 12) == 5, np.nan, v), m8, 4)


def test_draw_resamples():
    a = E.draw_resamples(4, 30, 50, rng=7)
    b = E.draw_resamples(4, 30, 50, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.tiles, b.tiles)          # a seed and its Generator agree
    assert a.tiles.shape == (50, 30) and (a.tiles.sum(1) == 30).all()
    assert (a.lights == 1).all()
    g = ["front", "back", "front", "front"]
    r = E.draw_resamples(4, 30, 50, rng=7, groups=g, resample_lights=True)
    assert (r.lights[:, 1] == 1).all()                      # a group of one keeps its light
    assert (r.lights[:, [0, 2, 3]].sum(1) == 3).all() and r.lights[:, 0].std() > 0


# --- intervals ------------------------------------------------------------------------------

COLOURS = np.array([[0.5, 0.3, 0.2], [0.2, 0.4, 0.6], [0.7, 0.6, 0.5], [0.3, 0.3, 0.3]])
OFFSETS = np.array([[0.03, -0.02, 0.0], [0.0, 0.02, -0.03], [-0.04, 0.0, 0.02], [0.02, 0.02, 0.02]])


@pytest.mark.parametrize("kind", ["gauss", "student"])
def test_bootstrap_interval_coverage(kind):
    """200 reference pairs (fixed generator) of 4 lights x 36 tiles: the 90 % interval of the
    debiased error covers the truth in 82-96 % of them (nominal 90 %; the percentile bootstrap on
    36 tiles runs ~1-2 % low, and 200 trials have a binomial sd of 2.1 %)."""
    rng = np.random.default_rng(8)
    h = 48
    t = np.broadcast_to(COLOURS[:, None, None, :], (4, h, h, 3))
    m = t + OFFSETS[:, None, None, :]
    truth = {"lab": math.sqrt(np.mean([rms_de(c + o, c, 1.0) ** 2 for c, o in zip(COLOURS, OFFSETS,
                                                                                 strict=True)])),
             "rgb": math.sqrt(np.mean(OFFSETS ** 2))}
    hits = {"lab": 0, "rgb": 0}
    n = 200
    for trial in range(n):
        r1, r2 = (t * (1 + 0.05 * noise(rng, t.shape, kind)) for _ in range(2))
        for space in hits:
            maps = np.stack([E.debiased_map(m[i], r1[i], r2[i], exposure=1.0, space=space)
                             for i in range(4)])
            iv = E.error_intervals(E.tile_sums(maps), b=400, rng=trial).overall
            hits[space] += iv.low <= truth[space] <= iv.high
    for space, k in hits.items():
        assert 0.82 <= k / n <= 0.96, (space, k / n)


def test_error_and_look_intervals():
    rng = np.random.default_rng(9)
    t = shaded(48, 48)
    groups = ["front", "side", "back", "side"]
    scale = np.array([1.0, 0.8, 0.3, 0.6])[:, None, None, None]
    ts = t[None] * scale
    model = ts * [1.03, 1.0, 0.98]
    lam = ts * [0.8, 0.9, 1.1]
    r1 = ts * (1 + 0.1 * rng.standard_normal(ts.shape))
    r2 = ts * (1 + 0.1 * rng.standard_normal(ts.shape))
    sm = E.tile_sums(np.stack([E.debiased_map(model[i], r1[i], r2[i]) for i in range(4)]))
    sl = E.tile_sums(np.stack([E.debiased_map(lam[i], r1[i], r2[i]) for i in range(4)]))
    iv = E.error_intervals(sm, groups)
    assert iv.overall.estimate == pytest.approx(math.sqrt(sm.mean()))
    assert iv.overall.low < iv.overall.estimate < iv.overall.high
    assert set(iv.per_group) == {"front", "side", "back"} and len(iv.per_light) == 4
    side = math.sqrt((sm.wv[1].sum() + sm.wv[3].sum()) / (sm.w[1].sum() + sm.w[3].sum()))
    assert iv.per_group["side"].estimate == pytest.approx(side)
    assert iv.per_light[2].estimate == pytest.approx(math.sqrt(sm.wv[2].sum() / sm.w[2].sum()))
    wide = E.error_intervals(sm, groups, resample_lights=True)
    assert wide.overall.half_width > iv.overall.half_width   # lights drawn too: wider
    look = E.look_intervals(sm, sl, groups)
    assert look.overall.estimate == pytest.approx(1 - math.sqrt(sm.mean()) / math.sqrt(sl.mean()))
    assert look.overall.low < look.overall.estimate < look.overall.high < 1
    # pairing: the same resamples for model and Lambert give a narrower interval than unpaired
    em = E.error_intervals(sm, b=2000, rng=1)
    res_a, res_b = E.draw_resamples(4, sm.n_tiles, rng=1), E.draw_resamples(4, sm.n_tiles, rng=2)
    st = lambda s, r: E._stats(s, r, None, True)["overall"][1]          # noqa: E731
    unpaired = 1 - st(sm, res_a) / st(sl, res_b)
    assert look.overall.half_width < (np.percentile(unpaired, 95) - np.percentile(unpaired, 5)) / 2
    assert em.overall == E.error_intervals(sm, resamples=res_a).overall   # the seed decides
    # plain mean ΔE00 and JND share through the same machinery (root=False)
    de = np.stack([E.score_maps(model[i], r1[i], r2[i])["jnd"] for i in range(4)])
    share = E.error_intervals(E.tile_sums(de), root=False)
    assert 0 <= share.overall.low <= share.overall.estimate <= share.overall.high <= 1


# --- selection ------------------------------------------------------------------------------

def candidates(t, r1, r2):
    """Three candidates cheapest first: true RMS ΔE*ab ≈ 4.20 (A), 1.14 (B), 0.95 (C)."""
    models = [t * [0.90, 1.0, 1.04], t * [0.97, 1.0, 1.0], t * [0.975, 1.0, 1.0]]
    sums = [E.tile_sums(E.debiased_map(m, r1, r2)) for m in models]
    return models, sums


def test_selection_is_stable_across_references():
    t = shaded(64, 64)
    e = 1 / np.percentile(t.max(-1), 99)
    models, _ = candidates(t, t, t)
    true = [rms_de(m, t, e) for m in models]
    assert true[0] - true[2] > 3 and 0.1 < true[1] - true[2] < 0.3     # the design
    picks = []
    for seed in (10, 11):                                    # two references, 5 % pixel noise
        r1, r2 = refs(t, 0.05, np.random.default_rng(seed))
        _, sums = candidates(t, r1, r2)
        both = E.select_paired(sums[::2])                   # A vs C: difference >> margin
        assert both.choice == 1 and both.best == 1
        assert both.diffs[0].low > E.MARGIN
        sel = E.select_paired(sums)                          # A, B, C: B is within the margin
        picks.append((both.choice, sel.choice))
        assert sel.best == 2 and sel.choice == 1
        assert sel.diffs[1].high < E.MARGIN and sel.diffs[2].estimate == 0.0
        d = sel.diffs[1]
        assert d.low <= true[1] - true[2] <= d.high + 0.05
        assert d.half_width < sel.errors[1].half_width       # paired: the shared noise cancels
        assert sel.errors[0].estimate == pytest.approx(math.sqrt(sums[0].mean()))
    assert picks[0] == picks[1]
    assert E.select_paired(sums, margin=0.0).choice == 2     # no margin: the best itself


# --- ceilings and spp -----------------------------------------------------------------------

def test_plain_ceiling():
    c = E.plain_ceiling(2.0, 10.0)
    assert c.value == pytest.approx(0.9) and c.perfect_error == 1.0 and not c.below
    assert E.plain_ceiling(4.0, 10.0).below
    assert math.isnan(E.plain_ceiling(1.0, 0.0).value) and not E.plain_ceiling(1.0, 0.0).below
    with pytest.raises(ValueError, match="floor_de00"):
        E.plain_ceiling(-1.0, 3.0)
    with pytest.raises(ValueError, match="e_lambert"):
        E.plain_ceiling(1.0, float("nan"))


def test_null_map_matches_a_perfect_model():
    """The null's products have mean 0 and the variance of a perfect model's products."""
    rng = np.random.default_rng(12)
    t = shaded(128, 128)
    e = 1.0
    for space in ("lab", "rgb"):
        perfect, null = [], []
        for _ in range(2):
            r1, r2 = refs(t, 0.1, rng)
            perfect.append(E.debiased_map(t, r1, r2, exposure=e, space=space).ravel())
            null.append(E.null_map(r1, r2, exposure=e, space=space).ravel())
        p, q = np.concatenate(perfect), np.concatenate(null)
        assert abs(q.mean()) < 3 * q.std() / math.sqrt(q.size)
        assert q.var() == pytest.approx(p.var(), rel=0.1), space


def test_debiased_ceiling_is_a_bound_for_a_perfect_model():
    """Over 200 reference pairs a perfect model's √D exceeds the ceiling's U in ~5 % (one-sided
    95 % bound): accepted 1-11 %."""
    rng = np.random.default_rng(13)
    t = shaded(32, 32)
    lam = t * [0.8, 0.9, 1.1]
    over, n, values = 0, 200, []
    for trial in range(n):
        r1, r2 = refs(t, 0.1, rng)
        null = E.tile_sums(E.null_map(r1, r2))
        c = E.debiased_ceiling(null, E.tile_sums(E.debiased_map(lam, r1, r2)), b=400, rng=trial)
        over += E.debiased_error(t, r1, r2).error > c.perfect_error
        values.append(c.value)
    assert 0.01 <= over / n <= 0.11, over / n
    assert 0.8 < np.mean(values) < 1.0
    # noise-free references: a perfect model is resolved exactly
    c0 = E.debiased_ceiling(E.tile_sums(E.null_map(t, t)), E.tile_sums(E.debiased_map(lam, t, t)))
    assert c0.value == 1.0 and c0.perfect_error == 0.0 and not c0.below
    # noisy references against a small Lambert error: flagged
    r1, r2 = refs(t, 0.4, rng)
    lam2 = t * [0.97, 1.0, 1.02]
    c = E.debiased_ceiling(E.tile_sums(E.null_map(r1, r2)),
                           E.tile_sums(E.debiased_map(lam2, r1, r2)))
    assert c.below and c.value < 0.9


def test_spp_for_half_width():
    assert E.spp_for_half_width(0.04, 1024) == 4096
    assert E.spp_for_half_width(0.02, 1024) == 1024
    assert E.spp_for_half_width(0.01, 1024) == 256
    assert E.spp_for_half_width(0.03, 512, target=0.01) == 4608
    for kw, name in (({"half_width": 0.0}, "half_width"), ({"spp": -1}, "spp"),
                     ({"target": float("nan")}, "target")):
        args = {"half_width": 0.04, "spp": 1024, **kw}
        with pytest.raises(ValueError, match=f"^{name}: "):
            E.spp_for_half_width(**args)


# --- argument validation --------------------------------------------------------------------

def test_bad_arguments():
    rng = np.random.default_rng(14)
    t = shaded(16, 16)
    r1, r2 = refs(t, 0.1, rng)
    s = E.tile_sums(E.debiased_map(t, r1, r2))
    cases = [
        (lambda: E.debiased_map(t, r1, r2, space="xyz"), "space: expected one of"),
        (lambda: E.debiased_map(t, r1, r2[:8]), "ref2: shape .* same resolution"),
        (lambda: E.debiased_map(t[:8], r1, r2), "model: shape .* reference resolution"),
        (lambda: E.debiased_map(t, r1, r2, exposure=-1.0), "exposure"),
        (lambda: E.debiased_map(t, r1, r2, space="scielab", ppd=0), "ppd"),
        (lambda: E.debiased_map(t, r1, r2, np.zeros((16, 16), bool)), "mask: no object pixels"),
        (lambda: E.null_map(r1, r2, space="scielab"), "space: .* use 'lab' or 'rgb'"),
        (lambda: E.debiased_map(np.full(t.shape, np.nan), r1, r2), "model: 768 non-finite"),
        (lambda: E.tile_sums(np.ones((2, 3, 4, 5))), r"values: expected \[H, W\]"),
        (lambda: E.tile_sums(np.ones((16, 16)), tile=0), "tile: expected"),
        (lambda: E.tile_sums(np.ones((2, 16, 16)), np.ones((3, 16, 16))), "mask: expected 2"),
        (lambda: E.error_intervals(s, level=1.5), r"level: expected .* \(0, 1\)"),
        (lambda: E.error_intervals(s, level="high"), "level: expected"),
        (lambda: E.error_intervals(s, rng="seed"), "rng: expected a numpy.random.Generator"),
        (lambda: E.error_intervals(s, ["a", "b"]), r"groups: expected one label per light \(1\)"),
        (lambda: E.error_intervals(s, resamples=E.draw_resamples(2, 3, 10)),
         "resamples: drawn for 2 lights x 3 tiles"),
        (lambda: E.draw_resamples(1, 0), "n_tiles: expected a positive int"),
        (lambda: E.select_paired([]), "candidates: none given"),
        (lambda: E.select_paired([s, s], margin=-1), "margin: expected a finite margin"),
        (lambda: E.select_paired([s, E.tile_sums(np.ones((16, 16)), tile=4)]),
         r"candidates\[1\]: its tiles or weights differ"),
        (lambda: E.look_intervals(s, E.tile_sums(np.ones((16, 16)), np.eye(16) > 0)),
         "lambert: its tiles or weights differ"),
    ]
    for fn, msg in cases:
        with pytest.raises(ValueError, match=msg):
            fn()
