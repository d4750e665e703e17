"""Scene description: presets, light sets, the split, hashing, and validation errors."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest
import trimesh

from difftrans import cli
from difftrans.scene import SceneError, describe_presets, load_scene, preset_scenes, scene_from_dict

PRESETS = ["blob_mesh", "bumpy_sphere", "capsule_spot", "ear_slab", "fog_volume", "marble_box",
           "marble_dielectric", "skin_sphere", "torus"]

SMALL_MESH = {"shape": "sphere", "radius": 10.0, "subdivisions": 2}


def base(**over) -> dict:
    d = {"scene": {"name": "t"}, "mesh": dict(SMALL_MESH), "material": {"preset": "skin1"},
         "camera": {"origin": [0.0, 0.0, 60.0], "resolution": [16, 16]},
         "lights": [{"name": "key", "position": [0.0, 0.0, 80.0], "intensity": 100.0}]}
    d.update(copy.deepcopy(over))
    return d


def test_preset_list():
    assert sorted(preset_scenes()) == PRESETS


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_loads(name):
    sc = load_scene(name, resolution=(20, 12))
    assert sc.name == name
    assert sc.resolution == (20, 12)
    assert sc.mesh.watertight
    assert len(sc.lights) >= 1 and len({lt.name for lt in sc.lights}) == len(sc.lights)
    assert set(sc.heldout) <= {lt.name for lt in sc.lights}
    assert 0 < len(sc.train_lights) < len(sc.lights)
    assert sc.kind == ("fog" if name == "fog_volume" else "object")
    with open(preset_scenes()[name], "rb") as f:
        spec = tomllib.load(f)
    assert sc.description == spec["scene"]["description"] != ""
    # every point/spot light is outside the object
    pts = np.array([lt.position for lt in sc.lights if lt.type in ("point", "spot")])
    if len(pts):
        assert not sc.mesh.contains(pts).any()
    assert name in sc.summary()


def test_cli_scenes_lists_every_preset_once(capsys):
    assert cli.main(["scenes"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert len(lines) == len(PRESETS)
    descs = dict(describe_presets())
    for name, line in zip(PRESETS, lines, strict=True):
        assert line.split()[0] == name
        assert line.rstrip().endswith(descs[name])


def test_ring_light_set_expands():
    d = base(lights=[])
    del d["lights"]
    d["light_sets"] = [{"name": "ring", "count": 6, "radius": 50.0, "elevation": 30.0,
                        "intensity": [1.0, 2.0, 3.0]}]
    sc = scene_from_dict(d)
    names = [lt.name for lt in sc.lights]
    assert names == [f"ring{i}" for i in range(6)]
    pos = np.array([lt.position for lt in sc.lights])
    c = sc.mesh.bounding_sphere[0]
    np.testing.assert_allclose(np.linalg.norm(pos - c, axis=1), 50.0, rtol=1e-9)
    # elevation above the (default y) axis plane
    np.testing.assert_allclose(np.degrees(np.arcsin((pos[:, 1] - c[1]) / 50.0)), 30.0, atol=1e-9)
    # light 0 on the camera's side (front light), then evenly spaced in azimuth
    cam = np.asarray(sc.camera.origin) - c
    assert np.dot(pos[0] - c, cam) > 0.8 * 50.0 * np.linalg.norm(cam) * math.cos(math.radians(30))
    az = np.arctan2(pos[:, 0] - c[0], pos[:, 2] - c[2])
    step = np.diff(np.unwrap(az))
    np.testing.assert_allclose(np.abs(step), 2 * np.pi / 6, atol=1e-9)
    assert all(lt.intensity == (1.0, 2.0, 3.0) for lt in sc.lights)
    # default split: every 4th light starting at index 2 (front light stays in training)
    assert sc.heldout == ("ring2",)


def test_default_heldout_every_fourth_of_eight():
    sc = load_scene("skin_sphere", resolution=(8, 8))
    assert [lt.name for lt in sc.lights] == [f"ring{i}" for i in range(8)]
    assert sc.heldout == ("ring2", "ring6")
    assert [lt.name for lt in sc.train_lights] == ["ring0", "ring1", "ring3", "ring4", "ring5", "ring7"]


def test_directional_spot_and_sphere_sets():
    d = base()
    del d["lights"]
    d["light_sets"] = [
        {"name": "sun", "type": "directional", "count": 4, "intensity": 1.0},
        {"name": "spot", "type": "spot", "count": 3, "radius": 70.0, "cutoff_angle": 10.0},
        {"name": "s", "pattern": "sphere", "count": 10, "radius": 40.0},
    ]
    d["split"] = {"heldout": ["sun1", "s3"]}
    sc = scene_from_dict(d)
    assert len(sc.lights) == 17
    assert sc.heldout == ("sun1", "s3")
    c = sc.mesh.bounding_sphere[0]
    for lt in sc.lights:
        if lt.type == "directional":
            assert np.linalg.norm(lt.direction) == pytest.approx(1.0)
        if lt.type == "spot":
            # aimed at the object's centre
            to_c = (c - np.asarray(lt.position)) / np.linalg.norm(c - np.asarray(lt.position))
            np.testing.assert_allclose(lt.direction, to_c, atol=1e-9)
            assert lt.cutoff_angle == 10.0 and lt.beam_width == 7.5
    sph = np.array([lt.position for lt in sc.lights if lt.name.startswith("s") and lt.type == "point"])
    assert len(sph) == 10
    np.testing.assert_allclose(np.linalg.norm(sph - c, axis=1), 40.0, rtol=1e-9)


def test_explicit_lights_get_default_names_and_types():
    d = base(lights=[{"position": [0, 0, 90]}, {"type": "directional", "direction": [0, 0, -2]},
                     {"type": "spot", "position": [0, 50, 0], "target": [0, 0, 0]}])
    sc = scene_from_dict(d)
    assert [lt.name for lt in sc.lights] == ["light0", "light1", "light2"]
    assert sc.lights[1].direction == (0.0, 0.0, -1.0)
    np.testing.assert_allclose(sc.lights[2].direction, [0, -1, 0])
    assert sc.heldout == ("light2",)


def test_integer_shape_parameters_stay_integers():
    sc = scene_from_dict(base(mesh={"shape": "torus", "sections": 24, "tube_sections": 12}))
    assert len(sc.mesh.faces) == 2 * 24 * 12


def test_hashes():
    a = scene_from_dict(base())
    b = scene_from_dict(base(lights=[{"name": "other", "position": [0.0, 0.0, 80.0],
                                      "intensity": 100.0}]))
    assert a.hash() == b.hash()  # lights are not part of the geometry hash
    assert a.lights[0].hash() == b.lights[0].hash()  # the name is not part of the light hash
    assert a.full_hash() != b.full_hash()
    c = scene_from_dict(base(material={"preset": "skin2"}))
    assert c.hash() != a.hash()
    assert a.with_resolution(17, 16).hash() != a.hash()
    assert a.lights[0].scaled(2.0).hash() != a.lights[0].hash()
    # the material's label does not change the image
    d = scene_from_dict(base(material={"preset": "skin1", "name": "renamed"}))
    assert d.hash() == a.hash()


def test_material_density_and_custom():
    sc = scene_from_dict(base(material={"preset": "marble", "density": 2.0}))
    np.testing.assert_allclose(sc.material.sigma_a, np.array([0.0021, 0.0041, 0.0071]) * 2)
    assert sc.eta == 1.5
    sc = scene_from_dict(base(material={"sigma_a": 0.1, "sigma_s_prime": [1, 2, 3], "eta": 1.0},
                              boundary={"type": "rough_dielectric", "eta": 1.4}))
    assert sc.material.sigma_s_prime == (1.0, 2.0, 3.0)
    assert sc.eta == 1.4


def test_load_scene_from_toml_file_with_relative_mesh(tmp_path):
    trimesh.creation.icosphere(subdivisions=2, radius=1.0).export(tmp_path / "ball.ply")
    (tmp_path / "s.toml").write_text(
        '[scene]\nname = "file"\n[mesh]\npath = "ball.ply"\nscale = 5.0\n'
        '[[lights]]\nposition = [0.0, 0.0, 50.0]\n')
    sc = load_scene(str(tmp_path / "s.toml"), resolution=(8, 8))
    assert sc.name == "file"
    assert sc.mesh.bounding_sphere[1] == pytest.approx(5.0)
    # default camera: on +z at six radii, looking at the centre
    np.testing.assert_allclose(sc.camera.origin, [0, 0, 30.0], atol=1e-6)
    (tmp_path / "bad.toml").write_text("[scene\n")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(str(tmp_path / "bad.toml"))
    with pytest.raises(SceneError, match="no such file"):
        load_scene(str(tmp_path / "missing.toml"))


# ---- validation ------------------------------------------------------------------------------

def _mesh_file_without_faces(tmp_path):
    p = tmp_path / "points.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    return str(p)


BAD = {
    "negative sigma_a": (dict(material={"sigma_a": [-0.1, 0.1, 0.1], "sigma_s_prime": 1.0}),
                         r"material\.sigma_a"),
    "nan sigma_s_prime": (dict(material={"sigma_a": 0.1, "sigma_s_prime": [1.0, math.nan, 1.0]}),
                          r"material\.sigma_s_prime"),
    "eta below 1": (dict(material={"preset": "skin1", "eta": 0.9}), r"material\.eta"),
    "boundary eta below 1": (dict(boundary={"type": "rough_dielectric", "eta": 0.5}), r"boundary\.eta"),
    "negative density": (dict(material={"preset": "skin1", "density": -1.0}), r"material\.density"),
    "preset and coefficients": (dict(material={"preset": "skin1", "sigma_a": 0.1}), "not both"),
    "unknown material preset": (dict(material={"preset": "jelly"}), r"material\.preset.*jelly"),
    "resolution 0": (dict(camera={"resolution": [0, 16]}), r"camera\.resolution"),
    "resolution fractional": (dict(camera={"resolution": [16.5, 16]}), r"camera\.resolution"),
    "resolution one number": (dict(camera={"resolution": [16]}), r"camera\.resolution"),
    "camera at target": (dict(camera={"origin": [0, 0, 0], "target": [0, 0, 0]}), r"camera\.target"),
    "fov": (dict(camera={"fov": 0.0}), r"camera\.fov"),
    "light inside": (dict(lights=[{"name": "buried", "position": [1.0, 2.0, 3.0]}]),
                     r"lights: light 'buried'.*inside"),
    "duplicate names": (dict(lights=[{"name": "a", "position": [0, 0, 80]},
                                     {"name": "a", "position": [0, 80, 0]}]),
                        r"lights\[1\]\.name: 'a' is already the name of lights\[0\].*unique.*rename"),
    "duplicate across sets": (dict(lights=[{"name": "ring0", "position": [0, 0, 80]}],
                                   light_sets=[{"name": "ring", "count": 2}]),
                              r"light_sets\[0\]\.name: this set generates 'ring0', already the name of lights\[0\]"),
    "no lights": (dict(lights=[]), r"lights: a scene needs"),
    "negative intensity": (dict(lights=[{"position": [0, 0, 80], "intensity": -1.0}]),
                           r"lights\[0\]\.intensity"),
    # finite in float64, inf once rendered in float32 (issue 30: the cache refused it, unnamed)
    "huge intensity": (dict(lights=[{"position": [0, 0, 80], "intensity": 1e300}]),
                       r"^lights\[0\]\.intensity: values must be <= 1e\+20"),
    "huge set intensity": (dict(light_sets=[{"count": 2, "intensity": 1e300}]),
                           r"^light_sets\[0\]\.intensity: values must be <= 1e\+20"),
    "light without position": (dict(lights=[{"type": "point"}]), r"lights\[0\]\.position"),
    "unknown light type": (dict(lights=[{"type": "area", "position": [0, 0, 80]}]), r"lights\[0\]\.type"),
    "spot beam wider than cutoff": (dict(lights=[{"type": "spot", "position": [0, 0, 80],
                                                  "target": [0, 0, 0], "cutoff_angle": 10.0,
                                                  "beam_width": 20.0}]), r"lights\[0\]\.beam_width"),
    "typo top level": (dict(materail={"preset": "skin1"}), r"scene file: unknown field.*materail"),
    "typo camera": (dict(camera={"fvo": 30.0}), r"camera: unknown field.*fvo"),
    "typo light": (dict(lights=[{"positon": [0, 0, 80]}]), r"lights\[0\]: unknown field.*positon"),
    "typo light set": (dict(light_sets=[{"cuont": 3}]), r"light_sets\[0\]: unknown field.*cuont"),
    "typo material": (dict(material={"preset": "skin1", "sigma_s": 1.0}), r"material: unknown field.*sigma_s"),
    "typo mesh shape parameter": (dict(mesh={"shape": "sphere", "raduis": 3.0}), r"mesh.*raduis"),
    "typo split": (dict(split={"held_out": ["key"]}), r"split: unknown field.*held_out"),
    "unknown heldout light": (dict(split={"heldout": ["nobody"]}), r"split\.heldout.*nobody"),
    "light set count": (dict(light_sets=[{"count": 0}]), r"light_sets\[0\]\.count"),
    "mesh shape and path": (dict(mesh={"shape": "sphere", "path": "x.obj"}), r"mesh: give exactly one"),
    "unknown shape": (dict(mesh={"shape": "teapot"}), r"mesh.*teapot"),
    "negative radius": (dict(mesh={"shape": "sphere", "radius": -1.0}), r"mesh\.radius"),
    "bad scale": (dict(mesh={"shape": "sphere", "scale": 0.0}), r"mesh\.scale"),
    "scene kind": (dict(scene={"kind": "smoke"}), r"scene\.kind"),
    "fog without backdrop": (dict(scene={"kind": "fog"}), r"backdrop"),
    "boundary type": (dict(boundary={"type": "mirror"}), r"boundary\.type"),
    "background": (dict(background={"type": "sky"}), r"background\.type"),
    "solid reflectance": (dict(solids=[{"shape": "box", "size": 2.0, "translate": [0, 0, 30],
                                        "reflectance": 1.5}]), r"solids\[0\]\.reflectance"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_names_the_field(case):
    over, pattern = BAD[case]
    with pytest.raises(SceneError, match=pattern):
        scene_from_dict(base(**over))


def test_unknown_preset():
    with pytest.raises(SceneError, match=r"scene: unknown preset 'skin_spher'.*skin_sphere"):
        load_scene("skin_spher")


@pytest.mark.parametrize("bad", [None, 123, "", ["skin_sphere"]])
def test_the_api_refuses_what_the_cli_refuses(bad):
    """``load_scene`` names the field for a non-string scene, and ``with_lights`` refuses an
    empty list as the TOML loader does (issue 30: AttributeError, a scene without lights)."""
    with pytest.raises(SceneError, match=r"^scene: expected a preset name or a path"):
        load_scene(bad)


def test_a_scene_without_lights_is_refused_by_the_api_too(tmp_path):
    import pathlib

    sc = load_scene(pathlib.Path(preset_scenes()["skin_sphere"]))  # a path object loads
    with pytest.raises(SceneError, match=r"^lights: a scene needs at least one light"):
        sc.with_lights([])


def test_missing_mesh_file(tmp_path):
    missing = str(tmp_path / "nothere.obj")
    with pytest.raises(SceneError, match=r"mesh\.path: no such file.*nothere\.obj"):
        scene_from_dict(base(mesh={"path": missing}))


def test_mesh_file_without_faces(tmp_path):
    with pytest.raises(SceneError, match=r"mesh\.path.*no triangle faces"):
        scene_from_dict(base(mesh={"path": _mesh_file_without_faces(tmp_path)}))


def test_mesh_file_with_unknown_field(tmp_path):
    p = tmp_path / "b.ply"
    trimesh.creation.icosphere(subdivisions=1).export(p)
    with pytest.raises(SceneError, match=r"mesh: unknown field.*radius"):
        scene_from_dict(base(mesh={"path": str(p), "radius": 3.0}))


def test_light_inside_a_non_convex_object_is_found():
    # in the tube of a torus (inside its bounding box and off the centre): inside
    with pytest.raises(SceneError, match="inside the object"):
        scene_from_dict(base(mesh={"shape": "torus", "sections": 24, "tube_sections": 12},
                             lights=[{"position": [10.0, 0.0, 0.0]}]))
    # in the hole: outside, accepted
    sc = scene_from_dict(base(mesh={"shape": "torus", "sections": 24, "tube_sections": 12},
                              lights=[{"position": [0.0, 0.0, 0.0]}]))
    assert sc.lights[0].position == (0.0, 0.0, 0.0)


def test_input_spec_is_not_mutated():
    d = base(light_sets=[{"count": 2}])
    before = copy.deepcopy(d)
    scene_from_dict(d)
    assert d == before
