"""The ``gltf`` export: the scene's mesh read back by trimesh (vertex and face counts, positions in
metres), the KHR material extensions' values round-tripped through the JSON against the fitted
parameters (Beer–Lambert attenuation, the diffuse reflect/transmit split, ior), and the
``--scene`` check: a wrong or missing scene is refused before anything is written, and nothing
is written outside ``--out``."""

from __future__ import annotations

import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from difftrans import cli
from difftrans.export import params_document_for
from difftrans.export.exporter import FORMATS, export

SCENE = "skin_sphere"


@functools.cache
def _scene(name=SCENE):
    from difftrans.scene import load_scene

    return load_scene(name)


def _params(folder, model_name, scene=SCENE, **fields):
    """A params.json for the preset scene (its hash) with some fields of some terms set."""
    from difftrans.render.model import prior_from_scene
    from difftrans.render.registry import make_model

    sc = _scene(scene)
    prior = prior_from_scene(sc)
    opts = fields.pop("options", {})
    model = make_model(model_name, prior, **opts)
    params = dict(model.random_init(jax.random.PRNGKey(1), prior, 0.2))
    for term, upd in fields.items():
        params[term] = params[term]._replace(**{k: jnp.asarray(v, jnp.float32) for k, v in upd.items()})
    doc = params_document_for(model, params, eta=sc.eta, boundary=sc.boundary.type,
                              roughness=sc.boundary.roughness, scene=sc.name, scene_hash=sc.hash())
    path = os.path.join(str(folder), f"{model_name}.json")
    with open(path, "w") as f:
        json.dump(doc, f)
    return path, model, params


def _listing(folder):
    return sorted(os.listdir(folder))


def test_depthmap_gltf_round_trip(tmp_path):
    assert "gltf" in FORMATS
    albedo, amp, sig = [0.5, 0.35, 0.25], [0.2, 0.15, 0.1], [0.2, 0.5, 1.1]
    params, model, _ = _params(tmp_path, "depthmap", options={"front": "lambert", "profile": "exp"},
                               lambert={"albedo": albedo},
                               transmission={"amplitude": amp, "sigma": sig})
    out = tmp_path / "out"
    before = _listing(tmp_path)
    paths = export(params, "gltf", str(out), scene=SCENE)
    assert _listing(tmp_path) == sorted(before + ["out"])  # nothing beside --out
    assert sorted(os.path.basename(p) for p in paths) == ["difftrans_depthmap.bin", "difftrans_depthmap.gltf"]
    assert all(os.path.dirname(p) == str(out) for p in paths)

    sc = _scene()
    loaded = trimesh.load(str(out / "difftrans_depthmap.gltf"), process=False)
    (geom,) = loaded.geometry.values()
    assert len(geom.vertices) == len(sc.mesh.vertices) and len(geom.faces) == len(sc.mesh.faces)
    np.testing.assert_allclose(geom.vertices, sc.mesh.vertices / 1000.0, atol=1e-7)  # metres
    np.testing.assert_array_equal(geom.faces, sc.mesh.faces)

    with open(out / "difftrans_depthmap.gltf") as f:
        doc = json.load(f)
    assert set(doc["extensionsUsed"]) >= {"KHR_materials_volume", "KHR_materials_diffuse_transmission",
                                          "KHR_materials_ior"}
    mat = doc["materials"][0]
    ext = mat["extensions"]
    vol = ext["KHR_materials_volume"]
    # Beer-Lambert: sigma = -ln(attenuationColor) / attenuationDistance (per m) = the fitted 1/mm * 1000
    sigma_back = -np.log(vol["attenuationColor"]) / vol["attenuationDistance"] / 1000.0
    np.testing.assert_allclose(sigma_back, sig, rtol=1e-5)
    assert vol["thicknessFactor"] == pytest.approx(model.terms[1].options["t_max"] / 1000.0)
    dt = ext["KHR_materials_diffuse_transmission"]
    f = dt["diffuseTransmissionFactor"]
    base = np.asarray(mat["pbrMetallicRoughness"]["baseColorFactor"][:3])
    # glTF: (1 - f) baseColor reflected, f colour transmitted; max a + max A <= 1: exact
    np.testing.assert_allclose((1.0 - f) * base, albedo, rtol=1e-5)
    np.testing.assert_allclose(f * np.asarray(dt["diffuseTransmissionColorFactor"]), amp, rtol=1e-5)
    assert ext["KHR_materials_ior"]["ior"] == pytest.approx(sc.eta)
    der = mat["extras"]["difftrans"]["derivation"]
    assert der["KHR_materials_volume.attenuationColor"]["exact"]
    assert der["pbrMetallicRoughness.baseColorFactor"]["exact"]
    assert not der["KHR_materials_volume.thicknessFactor"]["exact"]
    assert all("exact" in r and (r["exact"] or r["error"]) for r in der.values())
    assert mat["extras"]["difftrans"]["scene_hash"] == sc.hash()


def test_gltf_from_the_scene_material_when_nothing_is_fitted(tmp_path):
    albedo = [0.9, 0.6, 0.5]
    params, _, _ = _params(tmp_path, "lambert", lambert={"albedo": albedo})
    out = tmp_path / "o"
    export(params, "gltf", str(out), scene=SCENE)
    with open(out / "difftrans_lambert.gltf") as f:
        mat = json.load(f)["materials"][0]
    ext = mat["extensions"]
    assert ext["KHR_materials_diffuse_transmission"]["diffuseTransmissionFactor"] == 0.0
    np.testing.assert_allclose(mat["pbrMetallicRoughness"]["baseColorFactor"][:3], albedo, rtol=1e-6)
    m = _scene().material
    s_tr = np.sqrt(3.0 * np.asarray(m.sigma_a) * (np.asarray(m.sigma_a) + np.asarray(m.sigma_s_prime)))
    vol = ext["KHR_materials_volume"]
    np.testing.assert_allclose(-np.log(vol["attenuationColor"]) / vol["attenuationDistance"] / 1000.0,
                               s_tr, rtol=1e-5)
    der = mat["extras"]["difftrans"]["derivation"]
    assert not der["KHR_materials_volume.attenuationDistance"]["exact"]
    assert "scene material" in der["KHR_materials_volume.attenuationDistance"]["from"]
    assert ext["KHR_materials_specular"]["specularFactor"] == 0.0  # index-matched: no lobe


def _cli(args, capsys):
    capsys.readouterr()
    try:
        code = cli.main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def test_cli_refuses_a_wrong_or_missing_scene_before_writing(tmp_path, capsys):
    params, _, _ = _params(tmp_path, "lambert")
    out = tmp_path / "out"
    before = _listing(tmp_path)
    for extra, needle in (([], "--scene"), (["--scene", "capsule_spot"], "is not the scene"),
                          (["--scene", "no_such_preset"], "unknown preset"),
                          (["--scene", str(tmp_path / "missing.toml")], "no such file")):
        code, err = _cli(["export", params, "--format", "gltf", "--out", out, *extra], capsys)
        assert code == 2, err
        assert err.startswith("error: --scene") and needle in err, err
        assert not out.exists() and _listing(tmp_path) == before
    code, err = _cli(["export", params, "--format", "json", "--out", out, "--scene", SCENE], capsys)
    assert code == 2 and "only the gltf format" in err and not out.exists()
    code, err = _cli(["export", params, "--format", "gltf", "--out", out, "--scene", SCENE], capsys)
    assert code == 0, err
    assert _listing(out) == ["difftrans-outputs.json", "difftrans_lambert.bin", "difftrans_lambert.gltf"]
    assert _listing(tmp_path) == sorted(before + ["out"])
