"""Filament's subsurface model: a NumPy transcription of ``shading_model_subsurface.fs`` (the
forward lobe exp2(saturate(V·−L)·p − p), the back term saturate(NoL·t + 1 − t)·0.5, subsurfaceColor
·mix(back, 1, fwd)·(1 − t)·Fd_Lambert plus the Lambert diffuse with the shadow on the front only)
on random G-buffers, constant and map thickness; its limits (t = 1 is Lambert; t = 0, light behind
the viewer's line of sight gives the whole subsurfaceColor/π); jit/vmap; finite values and
gradients at degenerate inputs; recovery of known parameters; the Filament material export."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from difftrans.render.registry import make_model
from tests.render import engine_trick_fixtures as E
from tests.render import model_fixtures as F


def np_filament(p, buf, li, thickness: str, shadows: bool, bias: float = 0.1):
    """Filament's surfaceShading() of the subsurface model (Lambert Fd, no Fr), per sample."""
    s = F.np_screen(buf)
    pos, n, v = s["position"], s["normal"], s["view"]
    wi, e = F.np_incident(li.light, pos)
    NoL = np.clip(np.sum(n * wi, -1), 0.0, 1.0)  # light.NoL = saturate(dot(n, l))
    occlusion = F.np_pcf(li.shadow_map, pos, bias, normal=n) if shadows else 1.0
    if thickness == "map":
        t = np.clip(F.np_depth_thickness(li.depth_map, pos, bias) / float(p.thickness_range[0]), 0, 1)
    else:
        t = float(p.thickness[0])
    power = float(p.subsurface_power[0])
    albedo, colour = np.asarray(p.albedo, float), np.asarray(p.subsurface_color, float)
    fd = albedo / np.pi  # pixel.diffuseColor * Fd_Lambert()
    color = fd * (NoL * occlusion)[..., None]  # (Fd + Fr) * (NoL * occlusion), Fr = 0
    scatter_voh = np.clip(np.sum(v * -wi, -1), 0.0, 1.0)
    forward = np.exp2(scatter_voh * power - power)
    back = np.clip(NoL * t + (1.0 - t), 0.0, 1.0) * 0.5
    subsurface = (back * (1.0 - forward) + 1.0 * forward) * (1.0 - t)  # mix(back, 1, forward)
    color = color + colour * (subsurface / np.pi)[..., None]
    return s["mask"][..., None] * color * e


@pytest.mark.parametrize("config", ["filament", "filament_map"])
@pytest.mark.parametrize("kind", ["point", "spot", "directional"])
def test_matches_numpy_transcription_of_filaments_shader(config, kind):
    buf, li = F.random_case(31, h=8, w=8, kind=kind)
    m = F.make(config)
    p = F.params_of(config, seed=2, scale=0.6)
    o = m.terms[0].options
    got = np.asarray(F.render(config, p, buf, li), np.float64)
    want = np_filament(p["filament"], buf, li, o["thickness"], o["shadows"], o["bias"])
    assert want.max() > 0 and np.count_nonzero(want) > 0.4 * want.size
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-6 * want.max())


def test_thick_is_lambert_and_thin_back_light_is_the_subsurface_colour():
    """t = 1: the subsurface term vanishes and the model is Lambert (albedo/π·E·NoL·V); t = 0
    with the light from straight behind the object: NoL = 0 on the visible side, back = ½, so
    every visible sample gets subsurfaceColor/π·E·mix(½, 1, fwd), fwd = 2^{p(v_z − 1)}."""
    buf, li = F.random_case(32, h=8, w=8, kind="point")
    m = make_model("filament", F.PRIOR)
    p = m.init(F.PRIOR)
    lam = make_model("lambert", F.PRIOR)
    a = np.asarray(m(E.with_fields(p, "filament", thickness=[1.0]), buf, li))
    b = np.asarray(lam({"lambert": lam.init(F.PRIOR)["lambert"]._replace(albedo=p["filament"].albedo)},
                       buf, li))
    assert b.max() > 0
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9 * b.max())

    sbuf = E.sphere_buffers(12, 12)
    behind = E.sphere_light(E.directional((0.0, 0.0, 1.0)))  # travels +z: towards the camera
    thin = E.with_fields(p, "filament", thickness=[0.0], subsurface_color=[0.6, 0.4, 0.2])
    img = np.asarray(m(thin, sbuf, behind))
    mask = np.asarray(sbuf.screen.mask) > 0
    fwd = np.exp2(np.clip(np.asarray(sbuf.screen.view)[..., 2:], 0, 1) * 12.234 - 12.234)
    want = np.array([0.6, 0.4, 0.2]) / np.pi * np.array([1.0, 0.8, 0.6]) * (0.5 * (1 - fwd) + fwd)
    np.testing.assert_allclose(img[mask], want[mask], rtol=1e-5)


@pytest.mark.parametrize("config", ["filament", "filament_map"])
def test_degenerate_inputs_are_finite(config):
    """Thickness 0 and 1 exactly (map: every sample at zero thickness, or beyond the range), the
    light exactly behind a sample (v·−l = 1: the lobe's peak), back light (n·l = −1), an empty
    mask: finite images and gradients; the empty mask draws nothing."""
    buf, li = F.random_case(34, h=8, w=8, kind="directional")
    p = F.params_of(config, seed=4)
    fn = F.compiled(config)
    cases = []
    if config == "filament":
        cases += [(E.with_fields(p, "filament", thickness=[t]), buf, li) for t in (0.0, 1.0)]
    else:
        lm = li.depth_map
        for depth in (jnp.full_like(lm.depth, lm.far), jnp.zeros_like(lm.depth)):
            cases.append((p, buf, replace(li, depth_map=replace(lm, depth=depth))))
    s = buf.screen
    back_n = jnp.broadcast_to(li.light.direction, s.normal.shape) * s.mask[..., None]  # n.l = -1
    cases.append((p, replace(buf, screen=replace(s, normal=back_n)), li))
    k = int(np.argmax(np.asarray(s.mask).reshape(-1)))
    toward = -s.view.reshape(-1, 3)[k]  # the light travels along -view of a covered sample
    cases.append((p, buf, replace(li, light=li.light._replace(direction=toward))))
    empty = replace(s, mask=jnp.zeros_like(s.mask), position=s.position * 0, normal=s.normal * 0,
                    uv=s.uv * 0, view=s.view * 0)
    cases.append((p, replace(buf, screen=empty), li))
    for q, b, lt in cases:
        (_, img), g = fn(q, b, lt)
        assert np.all(np.isfinite(np.asarray(img)))
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(g))
    (_, img), g = fn(*cases[-1])
    assert float(jnp.max(jnp.abs(img))) == 0.0
    assert all(np.all(np.asarray(x) == 0) for x in jax.tree.leaves(g))


def _ring_lights():
    """Directional lights around the sphere: front, sides, behind (the forward lobe needs v·−l)."""
    dirs = [(0.3, -0.2, -1.0), (1.0, 0.0, -0.2), (-1.0, 0.3, 0.1), (0.2, 0.9, 0.4), (0.25, -0.1, 1.0),
            (-0.5, 0.0, 0.8)]
    return F.stack([E.sphere_light(E.directional(d)) for d in dirs])


def test_recovers_known_parameters():
    m = make_model("filament", F.PRIOR, shadows=False)
    buf = E.sphere_buffers(12, 12)
    lights = _ring_lights()
    p0 = m.init(F.PRIOR)
    truth = E.with_fields(p0, "filament", albedo=[0.6, 0.35, 0.2], subsurface_color=[0.5, 0.3, 0.15],
                          subsurface_power=[6.0], thickness=[0.3])
    got, c, c0 = E.recover(m, truth, p0, buf, lights, steps=60)
    assert c < 1e-8 * c0
    E.assert_recovered(got, truth, "filament", rtol=1e-2)


def test_engine_maps_the_filament_material_exactly():
    from difftrans.render.filament import FILAMENT

    t = make_model("filament", F.PRIOR).terms[0]
    p = t.init(F.PRIOR)._replace(subsurface_power=jnp.asarray([7.5]), thickness=jnp.asarray([0.25]))
    eng, missing = FILAMENT.engine(t, p)
    fil = eng["filament"]
    assert fil["shadingModel"] == "subsurface" and missing == []
    assert fil["subsurfacePower"] == {"value": 7.5, "exact": True}
    assert fil["thickness"] == {"value": 0.25, "exact": True}
    np.testing.assert_allclose(fil["subsurfaceColor"]["value"], np.asarray(p.subsurface_color), rtol=1e-6)
    np.testing.assert_allclose(fil["baseColor"]["value"], np.asarray(p.albedo), rtol=1e-6)
    block = eng["engines"]["filament_material"]  # engine.json's Filament block
    assert block["exact"] and block["fields"]["shadingModel"]["value"] == "subsurface"
    assert block["fields"]["subsurfacePower"] == {"value": 7.5, "exact": True}
    assert block["fields"]["thickness"] == {"value": 0.25, "exact": True}
    tm = make_model("filament", F.PRIOR, thickness="map").terms[0]
    eng, missing = FILAMENT.engine(tm, tm.init(F.PRIOR))
    th = eng["filament"]["thickness"]
    assert not th["exact"] and th["range_mm"] == 20.0 and "saturate" in th["per_fragment"]
    assert not eng["engines"]["filament_material"]["fields"]["thickness"]["exact"]
    assert any("depth map" in x for x in missing)
