"""Pass building: only the requested passes, caching, open meshes, and ``difftrans gbuffer``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from difftrans import cli, imageio
from difftrans.errors import InputError
from difftrans.passes import (
    PassOptions,
    build_buffers,
    build_inputs,
    build_light_inputs,
    gbuffer,
    lightmaps,
    uvmaps,
)
from difftrans.passes import build as passes
from difftrans.passes.raycast import raycaster
from difftrans.scene import SceneError, scene_from_dict

OPTS = PassOptions(supersample=1, shadow_resolution=64, uv_resolution=32, max_hits=16)


def _sphere_scene(res=(16, 16), **over):
    d = {"mesh": {"shape": "sphere", "radius": 10.0, "subdivisions": 2},
         "camera": {"origin": [0.0, 0.0, 60.0], "fov": 30.0, "resolution": list(res)},
         "lights": [{"name": "a", "position": [0.0, 30.0, 60.0]},
                    {"name": "b", "type": "directional", "direction": [1.0, 0.0, 0.0]}]}
    d.update(over)
    return scene_from_dict(d)


def _forbid(monkeypatch, module, name):
    def boom(*a, **k):
        raise AssertionError(f"{name} was computed but not requested")
    monkeypatch.setattr(module, name, boom)


def test_only_screen_is_built_when_asked(monkeypatch, tmp_path):
    # a mesh file without UVs: the screen pass needs no texture-space work
    path = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=10.0).export(path)
    sc = scene_from_dict({"mesh": {"path": str(path)}, "camera": {"resolution": [12, 12]},
                          "lights": [{"position": [0, 0, 90]}]})
    for mod, fn in ((gbuffer, "view_thickness"), (uvmaps, "uv_maps"),
                    (lightmaps, "render_light_map"), (gbuffer, "light_exact")):
        _forbid(monkeypatch, mod, fn)
    b = build_buffers(sc, {"screen"}, OPTS)
    assert b.view_thickness is None and b.uv is None and b.screen.curvature is None
    assert b.screen.mask.shape == (12, 12) and float(b.screen.mask.sum()) > 10
    li = build_light_inputs(sc, sc.lights, set(), OPTS)  # "screen" is implied
    assert li.depth_map is None and li.shadow_map is None and li.exact is None and li.backdrop is None
    assert li.light.intensity.shape == (1, 3)


def test_requested_passes_are_built_and_match_the_direct_functions():
    sc = _sphere_scene()
    si = build_inputs(sc, {"view_thickness", "uv", "curvature", "depth_map", "shadow_map", "exact"},
                      OPTS)
    b = si.buffers
    rc = raycaster(sc)
    direct = gbuffer.screen_buffers(rc, 1, curvature=True)
    for k, v in direct.items():
        np.testing.assert_array_equal(np.asarray(getattr(b.screen, k)), v)
    vt = gbuffer.view_thickness(rc, 1, OPTS.max_hits)
    np.testing.assert_array_equal(np.asarray(b.view_thickness.thickness), vt["thickness"])
    assert b.uv.mask.shape == (32, 32) and b.uv.curvature is not None
    assert si.light_names == ("a", "b")
    assert si.lights.depth_map.depth.shape == (2, 64, 64)
    # no solids: the shadow map is the object's depth map
    np.testing.assert_array_equal(np.asarray(si.lights.shadow_map.depth),
                                  np.asarray(si.lights.depth_map.depth))
    lm = lightmaps.render_light_map(rc, sc.light("b"), 64)
    np.testing.assert_array_equal(np.asarray(si.lights.depth_map.depth[1]), lm["depth"])
    ex = gbuffer.light_exact(rc, sc.light("a"), direct)
    np.testing.assert_array_equal(np.asarray(si.lights.exact.visible[0]), ex["visible"])
    assert si.subset(["b"]).depth_map.depth.shape == (1, 64, 64)
    assert si.describe()["lights"] == ["a", "b"]
    assert b.eta == pytest.approx(1.3) and not b.specular


def test_passes_are_cached(fresh_cache, monkeypatch):
    sc = _sphere_scene()
    first = build_buffers(sc, {"view_thickness", "uv"}, OPTS)
    li = build_light_inputs(sc, ["a"], {"depth_map"}, OPTS)
    for mod, fn in ((gbuffer, "screen_buffers"), (gbuffer, "view_thickness"),
                    (uvmaps, "uv_maps"), (lightmaps, "render_light_map")):
        _forbid(monkeypatch, mod, fn)
    again = build_buffers(sc, {"view_thickness", "uv"}, OPTS)
    np.testing.assert_array_equal(np.asarray(again.view_thickness.thickness),
                                  np.asarray(first.view_thickness.thickness))
    np.testing.assert_array_equal(np.asarray(again.uv.position), np.asarray(first.uv.position))
    li2 = build_light_inputs(sc, ["a"], {"depth_map"}, OPTS)
    np.testing.assert_array_equal(np.asarray(li2.depth_map.depth), np.asarray(li.depth_map.depth))
    # a different option is a different entry (would have to be computed)
    with pytest.raises(AssertionError, match="not requested"):
        build_light_inputs(sc, ["a"], {"depth_map"}, PassOptions(shadow_resolution=32))


def test_unknown_pass_and_empty_lights():
    sc = _sphere_scene()
    with pytest.raises(ValueError, match="unknown pass.*thickness"):
        build_buffers(sc, {"thickness"}, OPTS)
    with pytest.raises(ValueError, match="at least one light"):
        build_light_inputs(sc, [], {"depth_map"}, OPTS)
    with pytest.raises(InputError, match="nobody"):
        build_light_inputs(sc, ["nobody"], {"depth_map"}, OPTS)


@pytest.fixture
def open_scene_spec(tmp_path):
    """A sphere with its cap (facing the camera) cut away."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    keep = m.triangles_center[:, 2] < 8.5
    cut = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    cut.remove_unreferenced_vertices()
    path = tmp_path / "cup.obj"
    cut.export(path)
    return {"mesh": {"path": str(path)},
            "camera": {"origin": [0.0, 0.0, 60.0], "fov": 30.0, "resolution": [24, 24]},
            "lights": [{"name": "a", "position": [0.0, 0.0, 90.0]}]}


def test_open_mesh_needs_allow_open(open_scene_spec):
    sc = scene_from_dict(open_scene_spec)
    assert not sc.mesh.watertight and not sc.allow_open
    assert build_buffers(sc, {"screen", "uv"}, OPTS).uv is not None  # no thickness: fine
    for p in ({"view_thickness"}, {"depth_map"}, {"exact"}):
        with pytest.raises(ValueError, match=r"not watertight.*allow_open"):
            build_buffers(sc, p, OPTS) if p == {"view_thickness"} else build_light_inputs(
                sc, sc.lights, p, OPTS)


def test_open_mesh_thickness_is_flagged_invalid_through_the_hole(open_scene_spec):
    spec = dict(open_scene_spec)
    spec["mesh"] = dict(spec["mesh"], allow_open=True)
    sc = scene_from_dict(spec)
    assert sc.allow_open
    vt = build_buffers(sc, {"view_thickness"}, OPTS).view_thickness
    valid = np.asarray(vt.valid)
    thick = np.asarray(vt.thickness)
    rc = raycaster(sc)
    o, d = rc.camera_rays()
    # analytic: where the ray would enter the full sphere above the cut (z > 8.5), it enters the
    # hole and meets only the inside of the far wall: one exit, no entry
    oc = o
    bq = np.einsum("ij,ij->i", oc, d)
    disc = bq * bq - (np.einsum("ij,ij->i", oc, oc) - 100.0)
    t_in = np.where(disc > 0, -bq - np.sqrt(np.clip(disc, 0, None)), np.inf)
    z_in = o[:, 2] + d[:, 2] * t_in
    through_hole = (disc > 0) & (z_in > 8.8)
    wall = (disc > 30.0) & (z_in < 8.2)
    missed = disc < -5.0
    assert through_hole.sum() > 20 and wall.sum() > 20
    np.testing.assert_array_equal(valid.ravel()[through_hole], 0.0)
    np.testing.assert_array_equal(thick.ravel()[through_hole], 0.0)
    np.testing.assert_array_equal(valid.ravel()[wall | missed], 1.0)
    chord = 2 * np.sqrt(np.clip(disc, 0, None))
    np.testing.assert_allclose(thick.ravel()[wall], chord[wall], atol=0.15)


def test_cli_gbuffer_writes_every_buffer(tmp_path, capsys):
    out = tmp_path / "gb"
    assert cli.main(["gbuffer", "skin_sphere", "--out", str(out), "--res", "12", "12",
                     "--shadow-res", "64", "--uv-res", "32", "--lights", "1"]) == 0
    names = ["mask", "position", "normal", "geo_normal", "uv", "view", "distance", "curvature",
             "local_thickness", "thickness_view", "opaque_depth", "thickness_valid", "uv_mask", "uv_position",
             "uv_normal", "uv_chart", "uv_texels_per_mm", "light0_depth", "light0_normal",
             "light0_thickness_map", "light0_shadow_depth", "light0_visible_shadowmap",
             "light0_thickness_exact", "light0_inside_length", "light0_visible_exact"]
    for n in names:
        assert (out / f"{n}.exr").is_file() and (out / f"{n}.png").is_file(), n
    meta = json.loads((out / "gbuffer.json").read_text())
    assert sorted(meta["buffers"]) == sorted(names)
    assert meta["lights"] == ["ring0"]
    assert "wrote 25 buffers" in capsys.readouterr().out
    # contents: the EXRs hold the passes, PNGs are previews of the same size
    from difftrans.scene import load_scene

    sc = load_scene("skin_sphere", resolution=(12, 12))
    rc = raycaster(sc)
    th, _ = imageio.read_exr(str(out / "thickness_view.exr"))
    np.testing.assert_allclose(th[..., 0], gbuffer.view_thickness(rc)["thickness"], atol=1e-6)
    dm, _ = imageio.read_exr(str(out / "light0_depth.exr"))
    np.testing.assert_allclose(dm[..., 0], lightmaps.render_light_map(rc, sc.lights[0], 64)["depth"],
                               rtol=1e-6)
    uv, _ = imageio.read_exr(str(out / "uv.exr"))
    assert uv.shape == (12, 12, 3) and np.all(uv[..., 2] == 0)
    png = np.asarray(Image.open(out / "thickness_view.png"))
    assert png.shape == (12, 12, 3) and png.dtype == np.uint8
    assert np.asarray(Image.open(out / "uv_position.png")).shape == (32, 32, 3)


def test_cli_gbuffer_bad_scene(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["gbuffer", "nope", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and "unknown preset" in capsys.readouterr().err


def test_open_mesh_scene_error_is_a_scene_error(tmp_path):
    with pytest.raises(SceneError, match=r"mesh\.path"):
        scene_from_dict({"mesh": {"path": str(tmp_path / "none.ply")}, "lights": [{"position": [0, 0, 9]}]})
    assert passes.THICKNESS_PASSES == {"view_thickness", "depth_map", "exact", "local_thickness"}
