"""engine.json's per-engine blocks (``engines``): every field marked exact or approximate with its
error, the per-model material merged across terms (conflicts, ``divide_by``), what does not map,
and each engine's numbers against independent computations written out here from the engines'
formulas (Christensen & Burley's searchlight scaling, SeparableSSS's kernel, Godot's and HDRP's
transmittance, McAuley's wrap as Godot and Filament ship it) and from numeric integration."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, optimize

from difftrans.export import engine_mapping, params_document_for, parse_params
from difftrans.render import profiles as P
from tests.export import export_fixtures as X

#: the kinds whose engine hooks still return the older ad-hoc dicts instead of typed blocks
#: (issue 27): their configurations are left out of the typed-layout test, and
#: test_untyped_kinds_are_what_this_list_says fails once one of them is converted (so the list can
#: only shrink). Every other configuration, a new kind's included, is checked.
UNTYPED_KINDS = frozenset({"transmittance", "hdrp_transmission", "localthickness", "ssss"})
LABELS = tuple(k for k in X.CONFIGS if not {t.kind for t in X.built(k).terms} & UNTYPED_KINDS)
ENGINE_IDS = tuple(P.ENGINES)


def _with(label, **fields):
    """A loaded params document of a configuration with some fields of some terms replaced."""
    model, params = X.model_params(label, X.scene_for(label))
    params = dict(params)
    for term, upd in fields.items():
        params[term] = params[term]._replace(**{k: jnp.asarray(v, jnp.float32) for k, v in upd.items()})
    return parse_params(params_document_for(model, params))


@pytest.fixture(scope="module")
def docs():
    return {label: engine_mapping(X.loaded(label)) for label in LABELS}


def _blocks(doc):
    for eid, sec in doc["engines"].items():
        for term, blk in sec["terms"].items():
            yield eid, term, blk


@pytest.mark.parametrize("label", LABELS)
def test_every_field_is_marked_and_every_gap_is_listed(docs, label):
    doc = docs[label]
    assert doc["version"] == 2
    for eid, term, blk in _blocks(doc):
        assert blk["engine"] == P.ENGINES[eid][0] and blk["source"]
        assert blk["fields"], (eid, term)
        for name, f in blk["fields"].items():
            assert isinstance(f["exact"], bool), (eid, term, name)
            if not f["exact"]:
                e = f["error"]
                assert isinstance(e, str) and e or (isinstance(e, dict) and e["metric"]), (eid, name)
        assert blk["exact"] == all(f["exact"] for f in blk["fields"].values())
    for t in X.loaded(label).model.terms:
        for eid in ENGINE_IDS:
            sec = doc["engines"].get(eid)
            if sec is None or t.name not in sec["terms"]:  # no block: a line says why
                assert any(m.startswith(f"{t.name}") and eid in m for m in doc["does_not_map"]), \
                    (label, t.name, eid, doc["does_not_map"])
    for sec in doc["engines"].values():
        mat = sec["material"]
        assert mat["exact"] == (all(f["exact"] for f in mat["fields"].values())
                                and not mat["unmapped_terms"] and not mat["not_in_field_layout"])
        assert not any("overridable" in f for f in mat["fields"].values())


def test_untyped_kinds_are_what_this_list_says():
    """Each kind of UNTYPED_KINDS still writes a block without the typed layout (``engine`` and
    ``fields``), so the list is the known gap and nothing more."""
    seen = set()
    for label in X.CONFIGS:
        lp = X.loaded(label)
        kinds = {t.name: t.kind for t in lp.model.terms}
        for _, term, blk in _blocks(engine_mapping(lp)):
            if "engine" not in blk or "fields" not in blk:
                seen.add(kinds[term])
    assert seen == UNTYPED_KINDS


def test_lambert_maps_exactly_everywhere(docs):
    doc = docs["lambert_noshadow"]
    assert doc["does_not_map"] == []
    a = np.asarray(X.loaded("lambert_noshadow").params["lambert"].albedo, np.float64)
    assert set(doc["engines"]) == set(ENGINE_IDS)
    np.testing.assert_allclose(doc["engines"]["godot4_base_material"]["material"]["fields"]["albedo_color"]["value"],
                               a, rtol=1e-6)
    for eid in ("unreal_subsurface_profile", "unity_hdrp_diffusion_profile", "filament_material",
                "godot4_base_material", "gltf"):
        assert doc["engines"][eid]["material"]["exact"], eid


def test_burley_profile_in_substrate_unreal_and_hdrp():
    d, a, mix = np.array([1.2, 0.5, 0.25]), np.array([0.8, 0.5, 0.3]), np.array([0.1, 0.2, 0.4])
    doc = engine_mapping(_with("tsd_burley_none", tsd={"d": d, "albedo": a}))
    eng = doc["engines"]
    # Christensen & Burley 2015, perpendicular incidence: l = d (1.85 - A + 7 |A - 0.8|^3)
    mfp_mm = d * (1.85 - a + 7.0 * np.abs(a - 0.8) ** 3)
    sub = eng["unreal_substrate_slab"]["terms"]["tsd"]["fields"]
    np.testing.assert_allclose(sub["SSSMFP"]["value"], mfp_mm / 10.0, rtol=1e-6)
    assert sub["SSSMFP"]["exact"] and sub["SSSMFP"]["unit"] == "cm"
    assert sub["SubSurfaceType"]["value"] == "MSS_Diffusion"
    ue = eng["unreal_subsurface_profile"]["terms"]["tsd"]["fields"]
    np.testing.assert_allclose(ue["MeanFreePathDistance"]["value"], mfp_mm.max() / 10.0, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ue["MeanFreePathColor"]["value"]) * mfp_mm.max(), mfp_mm, rtol=1e-6)
    assert not ue["WorldUnitScale"]["exact"] and isinstance(ue["WorldUnitScale"]["error"], str)
    hd = eng["unity_hdrp_diffusion_profile"]["terms"]["tsd"]["fields"]
    np.testing.assert_allclose(hd["Scattering Distance"]["value"], d, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(hd["Scattering Color"]["value"]) * hd["Scattering Distance Multiplier"]["value"],
                               d, rtol=1e-6)
    assert hd["Scattering Distance"]["exact"] and hd["World Scale"]["value"] == 0.001
    tint = engine_mapping(_with("tsd", tsd={"mix": mix}))["engines"]["unreal_subsurface_profile"]
    np.testing.assert_allclose(tint["terms"]["tsd"]["fields"]["Tint"]["value"], 1.0 - mix, rtol=1e-6)


def _radial_cdf_numeric(density, r):
    """The share within r of a 2D radial density, by integrating 2 pi r R(r) (trapezoid)."""
    return integrate.cumulative_trapezoid(2.0 * np.pi * r * density(r), r, initial=0.0)


def test_gaussian_moment_match_and_its_cdf_error():
    sigma = np.array([1.0, 0.6, 0.3])
    doc = engine_mapping(_with("tsd", tsd={"sigma": sigma}))
    hd = doc["engines"]["unity_hdrp_diffusion_profile"]["terms"]["tsd"]["fields"]["Scattering Distance"]
    d = sigma / np.sqrt(7.0)
    np.testing.assert_allclose(hd["value"], d, rtol=1e-6)
    assert not hd["exact"]
    r = np.linspace(1e-7, 60.0, 600001)
    ks = []
    for c in range(3):
        s, dc = sigma[c], d[c]
        g = _radial_cdf_numeric(lambda x, s=s: np.exp(-x**2 / (2 * s * s)) / (2 * np.pi * s * s), r)
        b = _radial_cdf_numeric(lambda x, dc=dc: (np.exp(-x / dc) + np.exp(-x / (3 * dc))) / (8 * np.pi * dc * x), r)
        ks.append(np.abs(g - b).max())
    np.testing.assert_allclose(hd["error"]["value"], ks, atol=2e-3)
    assert 0.2 < min(ks)  # a Gaussian and a Burley profile with the same E[r^2] differ a lot


def test_separable_profile_matches_the_mean_squared_radius():
    d = np.array([1.2, 0.5, 0.25])
    mix = np.array([0.25, 0.16, 0.09])
    doc = engine_mapping(_with("tsd_burley_none", tsd={"d": d}))
    f = doc["engines"]["unreal_separable_profile"]["terms"]["tsd"]["fields"]
    # SeparableSSS.cpp: variances 0.0484 .. 7.41 mm^2, weights 0.100 .. 0.078, r / (0.001 + falloff),
    # offsets scaled by sssWidth / 3 (ScatterRadius, cm here)
    v = np.array([0.0484, 0.187, 0.567, 1.99, 7.41])
    w = np.array([0.100, 0.118, 0.113, 0.358, 0.078])
    fall = np.asarray(f["FalloffColor"]["value"])
    width_mm = f["ScatterRadius"]["value"] * 10.0
    r2 = 2.0 * (w @ v) / w.sum() * ((0.001 + fall) * width_mm / 3.0) ** 2
    np.testing.assert_allclose(r2, 14.0 * d**2, rtol=1e-6)  # Burley's E[r^2] = 14 d^2
    assert fall.max() == pytest.approx(1.0) and not f["FalloffColor"]["exact"]
    assert 0 < min(f["FalloffColor"]["error"]["value"]) < 1
    sep = engine_mapping(_with("tsd", tsd={"mix": mix}))["engines"]["unreal_separable_profile"]["terms"]["tsd"]
    s = np.asarray(sep["fields"]["SubsurfaceColor"]["value"])
    np.testing.assert_allclose((1.0 - s) ** 2, mix, rtol=1e-6)  # both passes keep (1 - s)^2 sharp


def test_depthmap_exp_in_hdrp_godot_gltf():
    amp, sig = np.array([0.3, 0.2, 0.1]), np.array([0.15, 0.3, 0.6])
    albedo = np.array([0.6, 0.4, 0.3])
    lp = _with("depthmap_exp_fresnel", transmission={"amplitude": amp, "sigma": sig},
               lambert={"albedo": albedo})
    doc = engine_mapping(lp)
    eng = doc["engines"]
    t_max = lp.model.terms[1].options["t_max"]
    # HDRP thick mode: T_baked(0) exp(-t S / 3) beyond the baked thickness 0: S = 3 sigma
    hd = eng["unity_hdrp_diffusion_profile"]["material"]["fields"]
    np.testing.assert_allclose(hd["Scattering Distance"]["value"], 1.0 / (3.0 * sig), rtol=1e-4)
    assert hd["Scattering Distance"]["exact"] and hd["Material Type"]["value"] == "Translucent"
    w = np.sin(np.radians(15.0))
    np.testing.assert_allclose(hd["Transmission Tint"]["value"], amp * (1 + w) / albedo, rtol=1e-4)
    assert hd["Transmission Tint"]["divided_by"] == "Base Color" and not hd["Transmission Tint"]["exact"]
    # Godot 4: albedo rgb a exp(-(8.25 z / depth)^2), fitted by an independent least squares
    t = np.linspace(0.0, t_max, 129)
    curve = amp * np.exp(-np.outer(t, sig))

    def res(x):  # each channel relative to its peak
        g = np.exp(-(8.25 * t / x[0]) ** 2)
        return ((np.outer(g, x[1:]) - curve) / curve.max(0)).ravel()

    go = eng["godot4_base_material"]["material"]["fields"]
    depth_mm = go["subsurf_scatter_transmittance_depth"]["value"] * 1000.0
    sol = optimize.least_squares(res, np.r_[depth_mm * 1.3, amp]).x
    ours = np.sum(res(np.r_[depth_mm, np.asarray(go["subsurf_scatter_transmittance_color"]["value"][:3])
                             * albedo]) ** 2)
    assert ours <= np.sum(res(sol) ** 2) * (1 + 1e-6)  # as good as an independent optimiser's fit
    assert depth_mm == pytest.approx(sol[0], rel=1e-3)
    np.testing.assert_allclose(go["subsurf_scatter_transmittance_color"]["value"][:3],
                               sol[1:] / albedo, rtol=1e-3)
    assert go["subsurf_scatter_transmittance_color"]["divided_by"] == "albedo_color"
    err = np.abs(res(sol).reshape(-1, 3)).max(0)
    assert np.all(np.asarray(go["subsurf_scatter_transmittance_depth"]["error"]["value"]) > 0.05)
    np.testing.assert_allclose(go["subsurf_scatter_transmittance_depth"]["error"]["value"], err, atol=1e-3)
    gl = eng["gltf"]["material"]["fields"]
    np.testing.assert_allclose(gl["attenuation_per_mm"]["value"], sig, rtol=1e-4)
    assert gl["attenuation_per_mm"]["exact"]
    assert any("Fresnel" in m for m in doc["does_not_map"])


def test_ramp_maps_through_its_exponential_fit():
    lp = X.loaded("depthmap_ramp")
    ramp = np.asarray(lp.params["transmission"].ramp, np.float64)
    t_max = lp.model.terms[1].options["t_max"]
    t = np.linspace(0.0, t_max, 129)
    curve = np.stack([np.interp(t, np.linspace(0, t_max, len(ramp)), ramp[:, c]) for c in range(3)], 1)
    rms = []
    for c in range(3):
        k, b = np.polyfit(t, np.log(curve[:, c]), 1)
        rms.append(np.sqrt(np.mean((np.log(curve[:, c]) - (k * t + b)) ** 2)))
    hd = engine_mapping(lp)["engines"]["unity_hdrp_diffusion_profile"]["terms"]["transmission"]
    e = hd["fields"]["Scattering Distance"]
    assert not e["exact"] and "log-RMS" in e["error"]["metric"]
    np.testing.assert_allclose(e["error"]["value"], rms, rtol=1e-3, atol=1e-6)


def test_wrap_in_godot_and_filament():
    w = np.array([0.3, 0.3, 0.3])
    lp = _with("wrap_energy_shadow", wrap={"wrap": w})
    g = engine_mapping(lp)["engines"]["godot4_base_material"]["terms"]["wrap"]["fields"]
    # the same function as Godot's Diffuse_Lambert_Wrap at roughness 0.3: no colour scale
    assert g["roughness"]["value"] == pytest.approx(0.3, abs=1e-9) and g["roughness"]["exact"]
    np.testing.assert_allclose(g["albedo_color"]["value"], np.asarray(lp.params["wrap"].albedo), rtol=1e-6)
    half = engine_mapping(_with("wrap_energy_shadow", wrap={"wrap": [0.5, 0.5, 0.5]}))["engines"]
    assert half["filament_material"]["terms"]["wrap"]["exact"]  # cloth's Fd_Wrap(n.l, 0.5)
    # per-channel wrap of the plain variant: one scalar wrap cannot match; the error is computed
    # here from Godot's formula max(0, (x + r)/(1 + r)^2) with the reported roughness and colour
    wv = np.array([0.1, 0.4, 0.8])
    lp = _with("wrap", wrap={"wrap": wv})
    a = np.asarray(lp.params["wrap"].albedo, np.float64)
    g = engine_mapping(lp)["engines"]["godot4_base_material"]["terms"]["wrap"]["fields"]
    r = g["roughness"]["value"]
    x = np.linspace(-1, 1, 4001)[:, None]
    fit = np.maximum((x + wv) / (1 + wv), 0.0)
    k = np.asarray(g["albedo_color"]["value"]) / a
    godot = k * np.maximum((x + r) / (1 + r) ** 2, 0.0)
    err = np.abs(godot - fit).max(0) / fit.max(0)
    assert not g["roughness"]["exact"]
    np.testing.assert_allclose(g["roughness"]["error"]["value"], err, atol=2e-3)
    assert err.max() > 0.05


def test_combined_lists_its_conflicts(docs):
    doc = docs["combined"]
    hd = doc["engines"]["unity_hdrp_diffusion_profile"]["material"]
    assert not hd["exact"] and {c["field"] for c in hd["conflicts"]} >= {"Scattering Distance"}
    assert hd["fields"]["Material Type"]["value"] == "Subsurface Scattering"
    assert hd["fields"]["Transmission"]["value"] is True  # the transmission term overrides the default
    assert any(m.startswith("unity_hdrp_diffusion_profile: Scattering Distance: terms tsd and "
                            "transmission") for m in doc["does_not_map"])


def test_fog_is_not_a_surface(docs):
    doc = docs["fog"]
    assert set(doc["engines"]) == {"gltf"}
    sig = np.asarray(X.loaded("fog").params["fog"].sigma, np.float64)
    np.testing.assert_allclose(doc["engines"]["gltf"]["material"]["fields"]["attenuation_per_mm"]["value"],
                               sig, rtol=1e-6)
    for eid in set(ENGINE_IDS) - {"gltf"}:
        assert any(m.startswith(f"fog: {eid}: volume fog") for m in doc["does_not_map"])


def test_conversions():
    a, d = np.array([0.2, 0.8, 0.95]), np.array([0.4, 1.0, 3.0])
    np.testing.assert_allclose(P.burley_d_from_mfp(P.burley_mfp(d, a), a), d)
    np.testing.assert_allclose(P.substrate_sss_mfp_cm(d, a), d * P.searchlight_scale(a) / 10)
    assert P.mm_to_cm(25.0) == 2.5 and P.cm_to_mm(2.5) == 25.0 and P.mm_to_m(1500.0) == 1.5
    t = np.linspace(0, 12, 97)
    A, D, e = P.burley_transmission_fit(t, 0.25 * a * (np.exp(-t[:, None] / d) + 3 * np.exp(-t[:, None] / (3 * d))))
    np.testing.assert_allclose(A, a, rtol=1e-5)
    np.testing.assert_allclose(D, d, rtol=1e-5)
    assert e.max() < 1e-5
    g = P.godot_transmittance_from_burley(a, d)
    assert g["depth_mm"] > 0 and np.all(g["max_rel_error"] > 0)
    amp, sig, rms = P.exponential_fit(t, 0.3 * np.exp(-np.outer(t, d)))
    np.testing.assert_allclose(sig, d, rtol=1e-9)
    assert rms.max() < 1e-9
    r = np.linspace(1e-7, 40, 400001)
    num = _radial_cdf_numeric(lambda x: 0.3 * np.exp(-x**2 / 0.8) / (0.8 * np.pi)
                              + 0.7 * np.exp(-x**2 / 4.0) / (4.0 * np.pi), r)
    np.testing.assert_allclose(P.gaussians_cdf(r[::1000], [0.4, 2.0], np.array([[0.3] * 3, [0.7] * 3]))[:, 0],
                               num[::1000], atol=1e-6)
    with pytest.raises(ValueError, match="err"):
        P.field(1.0, False)
