"""Export of the thickness-based transmission models (Jimenez transmittance, HDRP thick/thin,
Frostbite local thickness): the back-light term alone in the real GL driver under a light behind
the object (the shared GL check's light is in front, where these terms are nearly dark), and
their engine.json mappings checked against the engines' formulas written out here (Godot 4's
skin-mode transmittance, HDRP's profile fields)."""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
import pytest

from difftrans.export import engine_mapping, params_document_for, parse_params
from tests.export import export_fixtures as X

LABELS = [k for k in X.CONFIGS if k.startswith(("transmittance", "localthickness"))]
BACK_LIGHT = 3  # skin_sphere's ring3: behind the sphere and to the side, as the camera sees it
DEON = np.array([[0.0064, 0.233, 0.455, 0.649], [0.0484, 0.1, 0.336, 0.344],
                 [0.187, 0.118, 0.198, 0.0], [0.567, 0.113, 0.007, 0.007],
                 [1.99, 0.358, 0.004, 0.0], [7.41, 0.078, 0.0, 0.0]])


@functools.cache
def _scene():
    from tests.scenes import tiny

    return tiny("skin_sphere", X.RES)


def _back_only(label):
    """(model, params) with the front term's albedo zeroed: the image is the back-light term."""
    import jax

    from difftrans.render.model import prior_from_scene
    from difftrans.render.registry import make_model

    sc = _scene()
    prior = prior_from_scene(sc)
    name, opts = X.CONFIGS[label]
    model = make_model(name, prior, **opts)
    p = model.random_init(jax.random.PRNGKey(5), prior, 0.3)
    front = model.terms[0].name
    p[front] = p[front]._replace(albedo=jnp.zeros_like(p[front].albedo))
    return model, p


@pytest.mark.parametrize("label", LABELS)
def test_back_light_term_in_gl_matches_jax(label):
    pytest.importorskip("moderngl")
    from difftrans.export.gl import gl_available, shader_passes
    from difftrans.export.glcheck import check_model
    from difftrans.passes import PassOptions, build_inputs

    ok, why = gl_available()
    if not ok:
        pytest.skip(why)
    model, p = _back_only(label)
    sc = _scene()
    lp = parse_params(params_document_for(model, p, eta=sc.eta, boundary=sc.boundary.type,
                                          roughness=sc.boundary.roughness, scene=sc.name,
                                          scene_hash=sc.hash()))
    inp = build_inputs(sc, shader_passes(model), PassOptions(**X.PASS_KW))
    r = check_model(lp, inp, BACK_LIGHT, keep_images=True)
    covered = float((r.jax.max(-1) > 1e-3 * r.image_max).mean())
    assert r.image_max > 0 and covered > 0.05, "the back-light term must light part of the image"
    assert r.max_rel < 1e-4, r.row()
    assert r.mean_rel < 1e-5, r.row()


def _loaded(label, **fields):
    model, params = X.model_params(label, X.scene_for(label))
    term = model.terms[1]
    upd = {k: jnp.asarray(v, jnp.float32) for k, v in fields.items()}
    params = dict(params) | {term.name: params[term.name]._replace(**upd)}
    return parse_params(params_document_for(model, params)), term


def test_godot_skin_mode_is_the_jimenez_profile_exactly():
    """Godot 4 (scene_forward shader, SSS_MODE_SKIN): scale = 8.25 / transmittance_depth,
    d = scale·|z| (metres), profile(d)·color.a·clamp(boost − N·L, 0, 1)/π; with a grey tint the
    mapped depth and boost reproduce the fitted transmittance at every thickness."""
    lp, term = _loaded("transmittance", translucency=[0.6], tint=[0.4, 0.4, 0.4])
    eng = engine_mapping(lp)["engine"]["transmittance"]
    gd = eng["godot4_base_material"]
    assert gd["subsurf_scatter_transmittance_depth"]["exact"]
    assert gd["subsurf_scatter_transmittance_boost"]["exact"]
    assert gd["subsurf_scatter_transmittance_boost"]["value"] == pytest.approx(0.3)
    depth_m = gd["subsurf_scatter_transmittance_depth"]["value"]
    rgba = gd["subsurf_scatter_transmittance_color"]["rgba"]
    colour = gd["subsurf_scatter_transmittance_color"]
    assert colour["max_rel_error"] == pytest.approx(0.0, abs=1e-6)
    t_mm = np.linspace(0.0, 30.0, 61)
    d = 8.25 / depth_m * np.abs(t_mm / 1000.0)
    godot = sum(DEON[i, 1:] * np.exp(-(d[:, None] ** 2) / DEON[i, 0]) for i in range(6)) * rgba[3]
    s = 8.25 * (1 - 0.6) / term.options["width"]
    ours = 0.4 * sum(DEON[i, 1:] * np.exp(-((s * t_mm)[:, None] ** 2) / DEON[i, 0])
                     for i in range(6))
    np.testing.assert_allclose(godot, ours, rtol=1e-5, atol=1e-9)


def test_jimenez_burley_fit_reports_its_error():
    lp, term = _loaded("transmittance_fitted_nearest")
    eng = engine_mapping(lp)["engine"]["transmittance"]
    hd = eng["unity_hdrp_diffusion_profile"]
    assert hd["exact"] is False and 0.0 <= hd["max_rel_error"] < 1.0
    # the mapped HDRP curve, evaluated here, differs from the fitted one by at most that error
    from difftrans.render.transmittance import transmittance_curve

    p = lp.params[term.name]
    t = np.linspace(0.0, 20.0, 201)
    ours = transmittance_curve(term, p, t)
    d = np.asarray(hd["scattering_distance_mm"])
    a = np.asarray(hd["transmission_tint"])
    hdrp = 0.25 * a * (np.exp(-t[:, None] / d) + 3 * np.exp(-t[:, None] / (3 * d)))
    assert np.abs(hdrp - ours).max() / ours.max() <= hd["max_rel_error"] + 0.02


@pytest.mark.parametrize("label,mode", [("transmittance_hdrp_thick", "thick object"),
                                        ("transmittance_hdrp_thin", "thin object")])
def test_hdrp_profile_fields_are_the_fitted_values(label, mode):
    lp, term = _loaded(label, tint=[0.5, 0.3, 0.2], d=[3.0, 1.5, 0.7], remap=[0.8, 4.0])
    hd = engine_mapping(lp)["engine"]["hdrp_transmission"]["unity_hdrp_diffusion_profile"]
    assert hd["exact"] and hd["transmission_mode"] == mode and hd["world_scale"] == 0.001
    np.testing.assert_allclose(hd["scattering_distance_mm"], [3.0, 1.5, 0.7], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(hd["scattering_color"]) * hd["multiplier_mm"],
                               [3.0, 1.5, 0.7], rtol=1e-6)
    np.testing.assert_allclose(hd["thickness_remap_mm"], [0.8, 4.0], rtol=1e-6)
    np.testing.assert_allclose(hd["transmission_tint_times_albedo"], [0.5, 0.3, 0.2], rtol=1e-6)
    doc = engine_mapping(lp)
    assert any("hdrp_transmission" in m for m in doc["does_not_map"])


@pytest.mark.parametrize("label", LABELS)
def test_every_engine_entry_says_exact_or_approximate(label):
    lp = X.loaded(label)
    eng = engine_mapping(lp)["engine"]
    back = lp.model.terms[1].name
    entries = eng[back]
    for key, entry in entries.items():
        if isinstance(entry, dict) and key not in ("jimenez", "hdrp"):
            marks = [v for k, v in entry.items() if k == "exact"] + [
                v["exact"] for v in entry.values() if isinstance(v, dict) and "exact" in v]
            assert marks, f"{label}: {key} marks no field exact or approximate"
            for v in entry.values():  # an approximate field gives its error or its assumption
                if isinstance(v, dict) and v.get("exact") is False:
                    assert "max_rel_error" in v or "note" in v, (label, key)
            if entry.get("exact") is False:
                assert {"max_rel_error", "assumes", "note"} & set(entry), (label, key)
