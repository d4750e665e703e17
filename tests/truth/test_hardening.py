"""Hardening of the ground-truth layer (issue 15): verified mesh cache, output paths that cannot
leave ``out``, a clear error for an unusable ``DIFFTRANS_CACHE``, and media Mitsuba cannot render
refused or flagged before any work."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from difftrans import cache as cache_mod
from difftrans.errors import EnvironmentProblem
from difftrans.scene import load_scene, preset_scenes, scene_from_dict
from difftrans.truth import (
    MediumError,
    MediumWarning,
    Truth,
    check_medium,
    render_light,
    render_truth,
    save_truth,
    truth_settings,
)
from difftrans.truth import mitsuba_scene as ms
from difftrans.truth.render import render_scene_image


def _sphere(material=None, res=(12, 12), radius=10.0, **over):
    d = {"mesh": {"shape": "sphere", "radius": radius, "subdivisions": 2},
         "material": material or {"preset": "skin1"},
         "camera": {"origin": [0.0, 0.0, 60.0], "fov": 24.0, "resolution": list(res)},
         "lights": [{"name": "a", "position": [0.0, 20.0, 60.0], "intensity": 3000.0}]}
    d.update(over)
    return scene_from_dict(d)


def _files(root):
    return sorted(os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs)


# ---- mesh cache ----------------------------------------------------------------------------

@pytest.mark.parametrize("damage", ["truncate", "wrong_mesh", "garbage"])
def test_bad_mesh_cache_entry_is_detected_and_recreated(tmp_path, monkeypatch, damage):
    sc = _sphere()
    other = _sphere(radius=6.0)  # same topology: a PLY of exactly the same size
    monkeypatch.setenv("DIFFTRANS_CACHE", str(tmp_path / "fresh"))
    fresh, _ = render_scene_image(sc, sc.lights, 8, seed=4)
    monkeypatch.setenv("DIFFTRANS_CACHE", str(tmp_path / "cache"))
    path = ms.mesh_ply_path(sc.mesh)
    good = open(path, "rb").read()
    assert good == ms.ply_bytes(sc.mesh) and sc.mesh.hash() in os.path.basename(path)
    if damage == "truncate":
        with open(path, "r+b") as f:
            f.truncate(len(good) // 2)
    elif damage == "wrong_mesh":
        assert len(ms.ply_bytes(other.mesh)) == len(good)
        ms.write_ply(path, other.mesh)  # a valid PLY, of another mesh, under the right name
    else:
        with open(path, "wb") as f:
            f.write(os.urandom(len(good)))
    assert open(path, "rb").read() != good
    # the next use re-creates it ...
    assert ms.mesh_ply_path(sc.mesh) == path and open(path, "rb").read() == good
    # ... and a render with the damaged entry in place equals a fresh render
    ms.write_ply(path, other.mesh) if damage == "wrong_mesh" else open(path, "wb").close()
    img, _, hit = render_light(sc, sc.lights[0], 8, seed=4)
    assert not hit and open(path, "rb").read() == good
    np.testing.assert_allclose(img, fresh, rtol=1e-6, atol=1e-7)
    assert not [f for f in _files(tmp_path) if os.path.basename(f).startswith(".tmp")]


# ---- save_truth output paths ---------------------------------------------------------------

def _truth(names):
    n = len(names)
    return Truth(images=np.full((n, 4, 5, 3), 0.25, np.float32), alpha=np.ones((4, 5), np.float32),
                 lights=tuple(names), spp=1, seed=0, seconds=np.zeros(n), cached=np.ones(n, bool))


@pytest.mark.parametrize("name", ["../../escaped", "a/b", "..", ".hidden", "a b", "", "x" * 101,
                                  "back\\slash", "nul\0", "/abs", "ok..no", "é"])
def test_save_truth_refuses_unsafe_light_names(tmp_path, name):
    sc = _sphere()
    out = tmp_path / "deep" / "out"
    with pytest.raises(ValueError, match=r"lights\[1\]\.name") as exc:
        save_truth(sc, _truth(["fine", name]), str(out))
    assert "letters, digits" in str(exc.value)  # says the fix
    assert _files(tmp_path) == [] and not out.exists()  # nothing written, anywhere


def test_save_truth_refuses_names_that_clash(tmp_path):
    sc = _sphere()
    for names, bad in ((["Key", "key"], r"lights\[1\]\.name.*lights\[0\]\.name"),
                       (["a", "Manifest"], r"lights\[1\]\.name")):
        with pytest.raises(ValueError, match=bad):
            save_truth(sc, _truth(names), str(tmp_path / "o"))
    assert _files(tmp_path) == []
    m = save_truth(sc, _truth(["key-1", "rim.2", "b_3"]), str(tmp_path / "o"))
    assert sorted(_files(tmp_path / "o")) == ["b_3.exr", "key-1.exr", "manifest.json", "preview.png",
                                              "rim.2.exr"]
    assert m["settings"] == truth_settings(sc) and m["integrator"]["rr_depth"] == 105


def test_save_truth_stays_inside_a_symlinked_out(tmp_path):
    sc = _sphere()
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    save_truth(sc, _truth(["a"]), str(link))
    assert sorted(os.listdir(real)) == ["a.exr", "manifest.json", "preview.png"]


# ---- DIFFTRANS_CACHE -----------------------------------------------------------------------

def test_cache_root_that_is_a_file_is_a_clear_error(tmp_path, monkeypatch):
    f = tmp_path / "cachefile"
    f.write_text("not a folder")
    for value in (str(f), str(f / "sub"), "/proc/difftrans-cache"):
        monkeypatch.setenv("DIFFTRANS_CACHE", value)
        with pytest.raises(EnvironmentProblem, match="DIFFTRANS_CACHE") as exc:
            cache_mod.cache_root()
        assert "set DIFFTRANS_CACHE to a folder you can write" in str(exc.value)
        assert not isinstance(exc.value, OSError)
        with pytest.raises(EnvironmentProblem, match="DIFFTRANS_CACHE"):
            render_truth(_sphere(), spp=1)
    assert f.read_text() == "not a folder"


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write to a read-only folder")
def test_cache_root_without_write_permission_is_a_clear_error(tmp_path, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        monkeypatch.setenv("DIFFTRANS_CACHE", str(ro))
        with pytest.raises(EnvironmentProblem, match="DIFFTRANS_CACHE"):
            cache_mod.cache_root()
    finally:
        ro.chmod(0o700)


# ---- media Mitsuba cannot render -----------------------------------------------------------

@pytest.mark.parametrize("name", sorted(preset_scenes()))
def test_presets_pass_the_medium_check(name):
    for res in (None, (16, 16)):
        assert check_medium(load_scene(name, resolution=res), 4096) == []


def test_too_dense_medium_is_refused_before_any_work(fresh_cache):
    """Density 10⁴ (mean free path 7e-5 mm, 15x below Mitsuba's ray offset here) renders black
    (measured): refused with the limit and the fix, nothing rendered or cached."""
    sc = _sphere({"preset": "skin1", "density": 1e4})
    before = _files(fresh_cache)
    with pytest.raises(MediumError, match=r"^material: .*density.*σt <= 5\d\d\.\d mm⁻¹") as exc:
        render_truth(sc, spp=4)
    assert isinstance(exc.value, ValueError)
    with pytest.raises(MediumError):
        render_light(sc, sc.lights[0], 4)
    assert _files(fresh_cache) == before
    # the backdrop layer has no medium: not refused
    render_light(sc, sc.lights[0], 1, layer="no_volume")


def test_doubtful_media_warn_with_the_reason():
    dense = check_medium(_sphere({"preset": "skin1", "density": 100}, res=(16, 16)), 64)
    assert any("too dark" in w and "ray offset" in w for w in dense)
    assert any("far less than a pixel" in w for w in dense)
    forward = check_medium(_sphere({"preset": "marble", "g": 0.99}), 256)
    assert any(w.startswith("material.g = 0.99") and "100x" in w for w in forward)
    assert any("Russian-roulette limit" in w and "256 spp" in w for w in forward)
    # too deep to be anything but wrong: refused
    huge = scene_from_dict({"mesh": {"shape": "sphere", "radius": 300.0, "subdivisions": 2},
                            "material": {"name": "x", "sigma_a": 0.0, "sigma_s_prime": 1.0, "g": 0.9},
                            "camera": {"origin": [0, 0, 1800.0], "resolution": [8, 8]},
                            "lights": [{"position": [0, 0, 2000.0]}]})
    with pytest.raises(MediumError, match="light would be lost"):
        check_medium(huge, 64)
    with pytest.raises(ValueError, match="spp"):
        check_medium(_sphere(), 0)


def test_render_truth_warns_about_a_doubtful_medium(fresh_cache):
    sc = _sphere({"preset": "skin1", "density": 100}, res=(8, 8))
    with pytest.warns(MediumWarning, match="too dark"):
        tr = render_truth(sc, spp=2)
    assert tr.images[0][tr.alpha > 0.5].mean() > 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        render_truth(_sphere(res=(8, 8)), spp=2)  # an ordinary medium: silent
