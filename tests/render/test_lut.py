"""The fitted view-dependent lookup table (kind ``vlut``, model ``lut``): the lookup against NumPy
(bilinear; trilinear with thickness slices; the Bernstein v·l form), the smoothness penalty (zero
exactly for tables linear along each axis), the prior from a poorer model, the 3D atlas layout
and engine notes, recovery of a known table, the **generalisation** the penalty buys with few
training directions, and the cross-validated choice of its weights on training lights only.

Synthetic fits run on the analytic sphere (no Mitsuba) under directional lights at angle θ from
the view axis (v·l ≈ cos θ over the whole sphere: each light reaches a narrow band of v·l).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from difftrans.fit.losses import image_loss
from difftrans.fit.optimize import run_optimizer
from difftrans.fit.regularisation import choose_weights, default_grid, inner_folds
from difftrans.render.buffers import Buffers, LightInput
from difftrans.render.constraints import to_constrained, to_unconstrained
from difftrans.render.registry import make_model
from difftrans.render.tables import table_of
from difftrans.render.term import Axis
from difftrans.render.viewlut import VLutTable, lut_from_model, smoothness_penalty
from tests.configs import CONFIGS as ALL
from tests.render import model_fixtures as F

CONFIGS = {k: (c.model, c.options) for k, c in ALL.items()}

# ---------------------------------------------------------------------------------------------
# NumPy references
# ---------------------------------------------------------------------------------------------


def np_lookup(table, *coords_ranges):
    """Multilinear interpolation of a [K1, …, Kn, C] table at clamped coordinates (SciPy)."""
    table = np.asarray(table, float)
    grids = [np.linspace(lo, hi, k) for (_, lo, hi), k in zip(coords_ranges, table.shape, strict=False)]
    pts = np.stack([np.clip(x, lo, hi) for x, lo, hi in coords_ranges], -1)
    return np.stack([RegularGridInterpolator(grids, table[..., c])(pts) for c in range(table.shape[-1])], -1)


def np_bernstein(coef, k_vl):
    """[K_nl, K_vl(, K_t), 3] from Bernstein coefficients [K_nl, n + 1(, K_t), 3] in x = (v·l+1)/2."""
    coef = np.asarray(coef, float)
    n = coef.shape[1] - 1
    x = np.linspace(0.0, 1.0, k_vl)
    out = np.zeros((coef.shape[0], k_vl) + coef.shape[2:])
    for j, xj in enumerate(x):
        for k in range(n + 1):
            out[:, j] += coef[:, k] * math.comb(n, k) * xj**k * (1 - xj) ** (n - k)
    return out


def np_vlut(buf, li, term, p):
    """The term's radiance [Hk, Wk, 3] from its formula: mask · T(n·l, v·l[, t]) / π · E · V."""
    o = term.options
    s = F.np_screen(buf)
    wi, e = F.np_incident(li.light, s["position"])
    nl = np.sum(s["normal"] * wi, -1)
    vl = np.sum(s["view"] * wi, -1)
    table = np.asarray(p.table) if o["vl_form"] == "grid" else np_bernstein(p.coef, o["table_size"][1])
    coords = [(nl, -1.0, 1.0), (vl, -1.0, 1.0)]
    if o["slices"]:
        coords.append((F.np_depth_thickness(li.depth_map, s["position"], o["bias"]), 0.0, o["t_max"]))
    f = np_lookup(table, *coords)
    vis = 1.0
    if o["shadows"]:
        vis = np.where(nl > 0, F.np_pcf(li.shadow_map, s["position"], o["bias"], s["normal"]), 1.0)[..., None]
    return s["mask"][..., None] * f / np.pi * e * vis


@pytest.mark.parametrize("kind", ["point", "spot", "directional"])
@pytest.mark.parametrize("config", ["lut_monotone", "lut_poly", "lut_thick"])
def test_lookup_matches_numpy(config, kind):
    buf, li = F.random_case(31, h=12, w=12, kind=kind)
    p = F.params_of(config, seed=6)
    term = F.make(config).terms[0]
    ref = np_vlut(buf, li, term, p["vlut"])
    img = np.asarray(F.render(config, p, buf, li), float)
    assert np.abs(ref).max() > 0
    np.testing.assert_allclose(img, ref, rtol=2e-4, atol=1e-5 * np.abs(ref).max())


def test_lookup_reads_the_thickness_slices():
    """The same (n·l, v·l) with thicker depth-map readings moves along the slice axis: a table
    that is 1 in slice 0 and 0 in slice 1 falls linearly to 0 at t_max (and stays there)."""
    m = make_model("lut", F.PRIOR, slices=2, table_size=(3, 2), shadows=False)
    table = np.zeros((3, 2, 2, 3), np.float32)
    table[:, :, 0] = 1.0
    p = {"vlut": VLutTable(jnp.asarray(table))}
    buf, li = F.random_case(32, h=12, w=12, kind="point")
    img = np.asarray(jax.jit(m.__call__)(p, buf, li), float)
    s = F.np_screen(buf)
    _, e = F.np_incident(li.light, s["position"])
    t = F.np_depth_thickness(li.depth_map, s["position"], 0.1)
    want = s["mask"][..., None] * np.clip(1.0 - t / m.terms[0].options["t_max"], 0, 1)[..., None] / np.pi * e
    assert (t > m.terms[0].options["t_max"]).any() and ((t > 0) & (t < 20)).any()
    np.testing.assert_allclose(img, want, rtol=1e-4, atol=1e-6 * want.max())


def test_poly_form_is_a_quadratic_in_v_dot_l():
    """Degree-2 Bernstein coefficients expand to A + B·v·l + C·(v·l)² at every n·l texel (an
    exact quadratic through the table's 5 v·l texels), non-negative."""
    m = F.make("lut_poly")
    p = F.params_of("lut_poly", seed=7)["vlut"]
    table = np.asarray(m.terms[0].prepare(p, None), float)
    vl = np.linspace(-1, 1, table.shape[1])
    assert table.shape == (6, 5, 3) and table.min() >= 0
    for i in range(table.shape[0]):
        for c in range(3):
            fit = np.polyfit(vl, table[i, :, c], 2)
            np.testing.assert_allclose(np.polyval(fit, vl), table[i, :, c], atol=1e-6)
    np.testing.assert_allclose(table, np_bernstein(p.coef, 5), rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------------------------------------
# the penalty
# ---------------------------------------------------------------------------------------------


def test_penalty_is_zero_exactly_for_tables_linear_along_each_axis():
    i, j, k = np.meshgrid(np.arange(6.0), np.arange(5.0), np.arange(4.0), indexing="ij")
    # multilinear: linear along each axis separately (integers: the differences are exact)
    lin2 = np.stack([1 + i[..., 0] + 2 * j[..., 0] + 3 * i[..., 0] * j[..., 0]] * 3, -1)
    lin3 = np.stack([2 + i + j + k + i * j * k] * 3, -1)
    for table, w in ((lin2, (1.0, 1.0)), (lin3, (1.0, 1.0, 1.0))):
        assert float(smoothness_penalty(jnp.asarray(table, jnp.float32), w)) == 0.0
        bumped = table.copy()
        bumped[2, 2] += 1.0
        assert float(smoothness_penalty(jnp.asarray(bumped, jnp.float32), w)) > 0.0
    # curved along v·l only: only the v·l weight sees it; the penalty is quadratic in the table
    curved = np.stack([1 + (j[..., 0] - 2.0) ** 2] * 3, -1).astype(np.float32)
    assert float(smoothness_penalty(jnp.asarray(curved), (1.0, 0.0))) == 0.0
    pv = float(smoothness_penalty(jnp.asarray(curved), (0.0, 1.0)))
    assert pv > 0
    assert float(smoothness_penalty(jnp.asarray(7.5 * curved), (0.0, 1.0))) == pytest.approx(7.5 ** 2 * pv, rel=1e-5)
    # the reference value: mean (Δ²)² with Δ² = 2 at every interior v·l texel
    assert pv == pytest.approx(4.0, rel=1e-5)


def test_term_penalty_uses_its_weight_options():
    p = F.params_of("lut_thick", seed=2)["vlut"]
    m = make_model("lut", F.PRIOR, slices=2, table_size=(5, 2), shadows=False,
                   smooth_nl=0.5, smooth_vl=0.25, smooth_t=2.0)
    want = smoothness_penalty(p.table, (0.5, 0.25, 2.0))
    assert float(m.penalty({"vlut": p})) == pytest.approx(float(want), rel=1e-6)
    off = make_model("lut", F.PRIOR, smooth_nl=0.0, smooth_vl=0.0, smooth_t=0.0)
    assert off.terms[0].penalty is None  # no regulariser: lm may fit it
    # the weights are part of the term's identity (the jit cache must tell them apart)
    assert make_model("lut", F.PRIOR, smooth_vl=0.2) != make_model("lut", F.PRIOR)
    # the poly form penalises its expanded table
    q = F.params_of("lut_poly", seed=2)
    mp = F.make("lut_poly")
    table = mp.terms[0].prepare(q["vlut"], None)
    w = tuple(mp.terms[0].options[k] for k in ("smooth_nl", "smooth_vl"))
    assert float(mp.penalty(q)) == pytest.approx(float(smoothness_penalty(table, w)), rel=1e-6)


# ---------------------------------------------------------------------------------------------
# the prior from a poorer model, export layout and engine notes
# ---------------------------------------------------------------------------------------------


def test_default_init_is_wrap_lighting_from_the_material():
    m = make_model("lut", F.PRIOR)
    w = make_model("wrap", F.PRIOR).init(F.PRIOR)["wrap"]
    table = np.asarray(m.init(F.PRIOR)["vlut"].table, float)
    nl = np.linspace(-1, 1, 16)[:, None]
    want = np.asarray(w.albedo) * np.maximum((nl + np.asarray(w.wrap)) / (1 + np.asarray(w.wrap)), 0)
    want = np.maximum(want, 0.05 * want.max(axis=0))  # floored at 5 % of the channel's maximum
    for j in range(8):  # the same in every v·l column
        np.testing.assert_allclose(table[:, j], want, rtol=1e-5)


def test_lut_from_model_tabulates_wrap_and_depthmap():
    wrap = make_model("wrap", F.PRIOR, shadows=False)
    pw = {"wrap": wrap.init(F.PRIOR)["wrap"]._replace(albedo=jnp.asarray([0.7, 0.5, 0.3]),
                                                      wrap=jnp.asarray([0.5, 0.3, 0.1]))}
    term = make_model("lut", F.PRIOR, table_size=(9, 3)).terms[0]
    table = np.asarray(lut_from_model(wrap, pw, term, floor=0.0).table, float)
    nl = np.linspace(-1, 1, 9)[:, None]
    want = np.asarray(pw["wrap"].albedo) * np.maximum((nl + np.asarray(pw["wrap"].wrap)) / (1 + np.asarray(pw["wrap"].wrap)), 0)
    np.testing.assert_allclose(table, np.broadcast_to(np.maximum(want, 1e-4)[:, None], table.shape), rtol=1e-5, atol=1e-6)
    floored = np.asarray(lut_from_model(wrap, pw, term).table, float)  # the default start floor
    np.testing.assert_allclose(floored.min(axis=(0, 1)), 0.05 * want.max(axis=0), rtol=1e-5)
    # poly: the Bernstein coefficients of a v·l-independent function are that function
    tp = make_model("lut", F.PRIOR, table_size=(9, 3), vl_form="poly").terms[0]
    coef = np.asarray(lut_from_model(wrap, pw, tp, floor=0.0).coef, float)
    np.testing.assert_allclose(coef, np.broadcast_to(np.maximum(want, 1e-4)[:, None], coef.shape), rtol=1e-4, atol=1e-5)
    # depth-map transmission: slice s holds front(n·l) + ramp(t_s) (radiance ramp/π · E)
    dm = make_model("depthmap", F.PRIOR, shadows=False, front="lambert")
    pd = dm.init(F.PRIOR)
    ts = make_model("lut", F.PRIOR, table_size=(5, 2), slices=4, t_max=15.0).terms[0]
    table = np.asarray(lut_from_model(dm, pd, ts, floor=0.0).table, float)
    t_s = np.linspace(0, 15.0, 4)
    ramp = F.np_ramp(pd["transmission"].ramp, t_s, 0.0, dm.terms[1].options["t_max"])  # [4, 3]
    front = np.asarray(pd["lambert"].albedo) * np.maximum(np.linspace(-1, 1, 5), 0)[:, None]
    want = front[:, None, None] + ramp[None, None]
    np.testing.assert_allclose(table, np.broadcast_to(want, table.shape), rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="single"):
        lut_from_model(make_model("tsd", F.PRIOR), make_model("tsd", F.PRIOR).init(F.PRIOR), term)


def test_three_axis_table_is_a_slice_atlas():
    table = np.arange(4 * 3 * 2 * 3, dtype=np.float32).reshape(4, 3, 2, 3)
    axes = (Axis("n_dot_l", "cosine", -1, 1), Axis("v_dot_l", "cosine", -1, 1), Axis("thickness", "mm", 0, 5))
    lut = table_of("x", "t.table", table, axes, "v")
    assert (lut.width, lut.height, lut.v_texels, lut.w_texels) == (4, 6, 3, 2)
    for i in range(4):
        for j in range(3):
            for s in range(2):
                np.testing.assert_array_equal(lut.data[s * 3 + j, i], table[i, j, s])
    np.testing.assert_array_equal(lut.table(), table)


def test_engine_notes_mark_no_native_parameter():
    from difftrans.export import params_document_for, parse_params
    from difftrans.export.engine import engine_mapping

    for label in ("lut", "lut_thick_poly"):
        model, opts = CONFIGS[label]
        m = make_model(model, F.PRIOR, **opts)
        doc = engine_mapping(parse_params(params_document_for(m, m.init(F.PRIOR))))
        lut = doc["engine"]["subsurface_lut"]
        assert lut["engine_native"] is False and "subsurface LUT" in lut["usage"]
        assert any("no engine-native parameter" in m for m in doc["does_not_map"])
        assert ("thickness" in lut) == (label == "lut_thick_poly")


# ---------------------------------------------------------------------------------------------
# fits on the analytic sphere under directional lights
# ---------------------------------------------------------------------------------------------

RES = 16
BUF = Buffers(screen=F.sphere_screen(RES, RES))
MASK = jnp.asarray(np.asarray(BUF.screen.mask))
#: the fits' shared settings: no thickness, no shadows (directional lights on a lone sphere)
LUT = {"shadows": False}


def _light(theta_deg: float, elevation_deg: float = 20.0):
    th, el = math.radians(theta_deg), math.radians(elevation_deg)
    to_light = np.array([math.sin(th) * math.cos(el), math.sin(el), math.cos(th) * math.cos(el)])
    return F.light_arrays("directional", direction=-to_light, intensity=(1.0, 1.0, 1.0))


def _lights(thetas):
    return F.stack([LightInput(light=_light(t)) for t in thetas])


def _forward_lobe_table(k_nl=16, k_vl=8):
    """Wrap lighting plus a forward-scattering lobe exp(4(−v·l − 1)) on the back-lit side."""
    nl = np.linspace(-1, 1, k_nl)[:, None, None]
    vl = np.linspace(-1, 1, k_vl)[None, :, None]
    alb, w = np.array([0.8, 0.5, 0.35]), np.array([0.5, 0.3, 0.15])
    front = alb * np.maximum((nl + w) / (1 + w), 0)
    lobe = np.array([0.6, 0.25, 0.08]) * np.exp(4.0 * (-vl - 1.0)) * (1.0 - 0.5 * np.maximum(nl, 0))
    return (front + lobe).astype(np.float32)


def _render(model, p, lights):
    return jax.jit(model.render_lights)(p, BUF, lights)


def _exposure(images):
    return 1.0 / float(np.percentile(np.asarray(images)[:, np.asarray(MASK) > 0].max(-1), 99))


def _loss(images, targets, exposure):
    return float(image_loss(images, targets, MASK, "log", exposure))


def _fit(model, lights, targets, exposure, steps, p0=None, optimizer="adam"):
    cons = model.constraints

    def objective(u, data):
        p = to_constrained(cons, u)
        return image_loss(model.render_lights(p, BUF, lights), targets, MASK, "log", exposure) + model.penalty(p)

    u0 = to_unconstrained(cons, p0 if p0 is not None else model.init(F.PRIOR))
    res = run_optimizer(optimizer, objective, None, u0, None, steps=steps, lr=0.05, tol=0.0)
    return to_constrained(cons, res.u)


def test_fit_recovers_a_known_table():
    """A 6 × 3 table (wrap plus a forward lobe) from the images of 8 directions that span v·l
    (the images determine every texel: the Jacobian has full rank, condition number ~65): it
    comes back texel by texel,
    and a new direction is reproduced."""
    truth = make_model("lut", F.PRIOR, table_size=(6, 3), smooth_nl=0.0, smooth_vl=0.0, **LUT)
    table = _forward_lobe_table(6, 3)
    p_true = {"vlut": VLutTable(jnp.asarray(table))}
    lights = _lights((0, 25, 50, 75, 100, 125, 150, 175))
    targets = _render(truth, p_true, lights)
    exposure = _exposure(targets)
    p = _fit(truth, lights, targets, exposure, steps=1000)
    got = np.asarray(p["vlut"].table)
    print("recovery: texel error / table max: median", np.median(np.abs(got - table)) / table.max(),
          "max", np.abs(got - table).max() / table.max())
    # (the darkest back-lit texels, ~1 % of the maximum, weigh little in the log loss)
    np.testing.assert_allclose(got, table, rtol=0.05, atol=0.02 * table.max())
    new = _lights((60, 140))
    assert _loss(_render(truth, p, new), _render(truth, p_true, new), exposure) < 1e-5


@pytest.fixture(scope="module")
def few_directions():
    """A view-dependent target (forward lobe), 4 training directions and 4 held-out ones between
    and beyond them, the 16 × 8 table: the setting of the capacity-vs-generalisation measurement."""
    truth = make_model("lut", F.PRIOR, smooth_nl=0.0, smooth_vl=0.0, **LUT)
    p_true = {"vlut": VLutTable(jnp.asarray(_forward_lobe_table()))}
    train, held = (0, 70, 130, 170), (35, 100, 150, -120)
    t_train = _render(truth, p_true, _lights(train))
    t_held = _render(truth, p_true, _lights(held))
    return {"train": train, "held": held, "t_train": t_train, "t_held": t_held,
            "exposure": _exposure(t_train), "truth": truth, "p_true": p_true}


def test_regularised_table_generalises_to_held_out_directions(few_directions):
    """The smoothness penalty carries the table linearly between the v·l bands the training
    lights reach; without it the unseen columns stay at the prior. The regularised fit must be
    at least 2× better on held-out directions (measured: ~12×; fails without the penalty)."""
    d = few_directions
    scores = {}
    # weights for this log-loss fit (the defaults are sized for the default lab loss)
    for label, w in (("free", {"smooth_nl": 0.0, "smooth_vl": 0.0}),
                     ("regularised", {"smooth_nl": 0.003, "smooth_vl": 0.03})):
        m = make_model("lut", F.PRIOR, **w, **LUT)
        p = _fit(m, _lights(d["train"]), d["t_train"], d["exposure"], steps=150)
        scores[label] = (_loss(_render(m, p, _lights(d["train"])), d["t_train"], d["exposure"]),
                         _loss(_render(m, p, _lights(d["held"])), d["t_held"], d["exposure"]))
    print("generalisation (train loss, held-out loss):", scores)
    assert scores["free"][0] < 2e-4  # the free table fits its training lights ...
    assert scores["regularised"][1] < 0.5 * scores["free"][1]  # ... and generalises worse


@dataclass
class _Inputs:
    buffers: Buffers
    lights: LightInput
    light_names: tuple

    def subset(self, names):
        idx = jnp.asarray([self.light_names.index(n) for n in names])
        return jax.tree.map(lambda x: x[idx], self.lights)


@dataclass
class _Data:
    """The fields of a FitData that choose_weights (through run_fit) reads."""

    inputs: _Inputs
    fit_lights: tuple
    targets: np.ndarray
    weight: np.ndarray
    exposure: float
    prior: object
    folds: tuple = ()
    halves: tuple | None = None

    @property
    def film(self):
        return np.ones_like(self.weight)

    def light_exposures(self):
        return np.full(len(self.fit_lights), self.exposure, np.float32)


def test_weights_are_chosen_by_cross_validation_on_training_lights_only(few_directions):
    from difftrans.fit.fitting import FitConfig

    d = few_directions
    names = tuple(f"t{t}" for t in d["train"])
    data = _Data(_Inputs(BUF, _lights(d["train"]), names), names, np.asarray(d["t_train"]),
                 np.asarray(MASK), d["exposure"], F.PRIOR)
    model = make_model("lut", F.PRIOR, **LUT)
    grid = [{"smooth_nl": 0.0, "smooth_vl": 0.0}, {"smooth_nl": 0.001, "smooth_vl": 0.01}]
    cfg = FitConfig(steps=100, tol=0.0, loss="log")
    choice = choose_weights(model, data, cfg, grid=grid, criterion="loss")
    print(choice.markdown())
    assert len(choice.folds) == 4 and all(len(v) == 1 for _, v in choice.folds)  # leave one out
    assert [r["weights"] for r in choice.rows] == grid
    assert all(len(r["folds"]) == 4 and r["loss"] > 0 and r["delta_e00"] > 0 for r in choice.rows)
    assert choice.weights == grid[1]  # the penalty generalises within the training lights too
    assert choice.rows[1]["loss"] < choice.rows[0]["loss"]
    chosen = choice.apply(model)
    assert chosen.terms[0].options["smooth_vl"] == 0.01
    assert choice.report()["grid"][1]["chosen"]
    # a light outside the training renders cannot take part (nested: never the scored light)
    with pytest.raises(ValueError, match="no training render"):
        choose_weights(model, data, cfg, grid=grid, lights=names[:3] + ("scored",))
    # with outer folds every light is scored somewhere: the outer fold's lights must be given
    outer = _Data(data.inputs, names, data.targets, data.weight, data.exposure, F.PRIOR,
                  folds=((names[:2], names[2:]), (names[2:], names[:2])))
    with pytest.raises(ValueError, match="outer fold"):
        choose_weights(model, outer, cfg, grid=grid)


def test_inner_folds_and_default_grid():
    assert inner_folds(("a", "b", "c")) == ((("b", "c"), ("a",)), (("a", "c"), ("b",)), (("a", "b"), ("c",)))
    assert inner_folds(("a", "b", "c", "d"), 2) == ((("b", "d"), ("a", "c")), (("a", "c"), ("b", "d")))
    assert inner_folds(("a", "b"), [(("a",), ("b",))]) == ((("a",), ("b",)),)
    with pytest.raises(ValueError, match="never choose"):
        inner_folds(("a", "b"), [(("a",), ("z",))])
    with pytest.raises(ValueError, match=">= 2 training lights"):
        inner_folds(("a",))
    grid = default_grid(make_model("lut", F.PRIOR))
    own = make_model("lut", F.PRIOR).terms[0].options
    assert grid[0] == {"smooth_nl": 0.0, "smooth_vl": 0.0}
    assert grid[2] == {"smooth_nl": own["smooth_nl"], "smooth_vl": own["smooth_vl"]}
    assert "smooth_t" in default_grid(make_model("lut", F.PRIOR, slices=4))[1]
    with pytest.raises(ValueError, match="no term has a penalty"):
        default_grid(make_model("wrap", F.PRIOR))
