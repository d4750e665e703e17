"""Mitsuba 3 ground truth: every preset renders, physics sanity (absorbers, linearity, Beer–Lambert
through an index-matched boundary), and the files written by save_truth and ``difftrans render``."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from PIL import Image

from difftrans import cli, imageio
from difftrans.errors import InputError
from difftrans.scene import load_scene, preset_scenes, scene_from_dict
from difftrans.truth import render_environment, render_light, render_truth, save_truth
from difftrans.truth.render import render_scene_image

RES = (24, 24)


@pytest.mark.parametrize("name", sorted(preset_scenes()))
def test_every_preset_renders(tiny_scene, name):
    sc = tiny_scene(name, res=RES, n_lights=1)
    tr = render_truth(sc, spp=16)
    assert tr.images.shape == (1, 24, 24, 3) and tr.alpha.shape == (24, 24)
    img = tr.images[0]
    assert np.all(np.isfinite(img)) and img.min() >= 0.0
    assert 0.0 <= tr.alpha.min() and tr.alpha.max() <= 1.0 + 1e-6
    obj = tr.alpha > 0.5
    assert obj.sum() >= 10, "the object should cover part of the frame"
    assert img[obj].mean() > 1e-3, "the lit object must not be black"
    if sc.backdrop is None:
        # black background, delta lights: nothing reaches the camera past the object
        assert np.all(img[tr.alpha == 0] == 0)
    assert tr.lights == (sc.lights[0].name,)
    assert tr.spp == 16


def _sphere_scene(material, res=RES, **over):
    d = {"mesh": {"shape": "sphere", "radius": 10.0, "subdivisions": 4},
         "material": material,
         "camera": {"origin": [0.0, 0.0, 60.0], "fov": 24.0, "resolution": list(res)},
         "lights": [{"name": "front", "position": [20.0, 30.0, 60.0], "intensity": 4000.0},
                    {"name": "side", "position": [60.0, 10.0, 0.0], "intensity": 4000.0}]}
    d.update(over)
    return scene_from_dict(d)


def test_pure_absorber_renders_black_on_the_object():
    ink = _sphere_scene({"name": "ink", "sigma_a": [2.0, 2.0, 2.0], "sigma_s_prime": 0.0})
    tr = render_truth(ink, spp=16)
    assert tr.alpha.max() == pytest.approx(1.0)  # the object is there...
    np.testing.assert_array_equal(tr.images, 0.0)  # ...and scatters nothing (albedo 0)
    # the same geometry with scattering is lit: the zero above is the material, not the set-up
    milk = _sphere_scene({"preset": "skimmilk"})
    assert render_truth(milk, ["front"], spp=16).images[0][tr.alpha > 0.5].mean() > 1e-2


def test_image_is_linear_in_intensity():
    sc = _sphere_scene({"preset": "skin1"})
    lt = sc.light("front")
    a, _ = render_scene_image(sc, [lt], 16, seed=3)
    b, _ = render_scene_image(sc, [lt.scaled(3.0)], 16, seed=3)
    assert a[..., :3].max() > 0.05
    # same seed, same paths: exactly proportional up to float rounding
    np.testing.assert_allclose(b[..., :3], 3.0 * a[..., :3], rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(b[..., 3], a[..., 3])


def test_two_lights_are_the_sum_of_per_light_renders():
    """Rendering is linear in the lights. The two-light render samples one emitter per NEE event,
    so its noise differs from the sum's: compare the per-pixel difference D = both − (a + b),
    whose pixels are independent with mean 0 under linearity, by a z-test of its mean."""
    sc = _sphere_scene({"preset": "skin1"})
    both, _ = render_scene_image(sc, list(sc.lights), 32, seed=0)
    a, _, _ = render_light(sc, sc.light("front"), 32, seed=0)
    b, _, _ = render_light(sc, sc.light("side"), 32, seed=0)
    obj = both[..., 3] > 0.99
    n = int(obj.sum())
    assert n > 100
    for c in range(3):
        d = (both[..., c] - a[..., c] - b[..., c])[obj]
        ref = (a[..., c] + b[..., c])[obj].mean()
        se = d.std(ddof=1) / np.sqrt(n)
        assert abs(d.mean()) < 4.0 * se, f"channel {c}: bias {d.mean():.4g} vs s.e. {se:.3g}"
        assert abs(d.mean()) < 0.03 * ref
        # the test has power: a missing light would be many standard errors away
        assert min(a[..., c][obj].mean(), b[..., c][obj].mean()) > 10 * se


def test_absorber_transmittance_is_beer_lambert():
    """An index-matched pure absorber in front of a constant environment: each pixel sees the
    background attenuated by exp(−σa·chord) (σa in mm⁻¹, world in mm, per channel)."""
    sigma_a = np.array([0.02, 0.05, 0.1])
    sc = _sphere_scene({"name": "dye", "sigma_a": sigma_a.tolist(), "sigma_s_prime": 0.0},
                       res=(25, 25), background={"type": "constant", "radiance": 0.5})
    spp = 128
    env = render_environment(sc, spp=spp)
    assert env is not None and env.shape == (25, 25, 3)
    # analytic chord of the pixel-centre ray (camera at z = 60 looking at the sphere centre)
    w = 25
    t = np.tan(np.radians(24.0) / 2)
    x = (2 * (np.arange(w) + 0.5) / w - 1) * t
    xx, yy = np.meshgrid(x, x)
    d = np.stack([xx, yy, -np.ones_like(xx)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.array([0.0, 0.0, 60.0])
    b2 = 60.0**2 - (d @ -o) ** 2  # squared distance of the ray from the centre
    chord = 2 * np.sqrt(np.clip(100.0 - b2, 0, None))
    inner = b2 < 0.6**2 * 100.0  # well inside the silhouette (smooth over a pixel)
    expect = 0.5 * np.exp(-chord[..., None] * sigma_a)
    # the volumetric path tracer estimates transmittance stochastically (free-flight sampling):
    # per pixel within 6 binomial standard errors (worst of ~330 is 4.7), on average over the disc
    # within 1.5 % (observed 0.3 %)
    se = 0.5 * np.sqrt(expect / 0.5 * (1 - expect / 0.5) / spp)
    assert np.all(np.abs(env[inner] - expect[inner]) < 6 * se[inner] + 1e-3)
    np.testing.assert_allclose(env[inner].mean(0), expect[inner].mean(0), rtol=0.015)
    # the transmittance falls off towards the centre as the chord grows (per channel)
    assert np.all(env[12, 12] < env[12, 5]) and env[12, 12, 0] > env[12, 12, 1] > env[12, 12, 2]
    # outside the object the background is seen unattenuated
    np.testing.assert_allclose(env[0, 0], 0.5, rtol=1e-5)
    # a black background has no environment layer
    assert render_environment(_sphere_scene({"preset": "skin1"}), spp=4) is None


def test_fog_backdrop_layer():
    sc = load_scene("fog_volume", resolution=(16, 16))
    lt = sc.lights[0]
    full, _, _ = render_light(sc, lt, 8, seed=1)
    bare, meta, _ = render_light(sc, lt, 8, seed=1, layer="no_volume")
    assert meta["layer"] == "no_volume"
    assert np.all(np.isfinite(bare)) and bare[..., :3].mean() > 0
    assert not np.allclose(full, bare)  # the fog changes the image
    with pytest.raises(ValueError, match="layer"):
        render_light(sc, lt, 8, layer="volume_only")


def test_bad_spp_and_light_names():
    sc = _sphere_scene({"preset": "skin1"})
    for spp in (0, -4, 2.5, True):
        with pytest.raises(ValueError, match="spp"):
            render_truth(sc, spp=spp)
    with pytest.raises(InputError, match="nobody"):
        render_truth(sc, ["nobody"], spp=4)


def test_save_truth_writes_exrs_preview_and_manifest(tmp_path):
    sc = _sphere_scene({"preset": "skin1"}, res=(16, 12))
    tr = render_truth(sc, spp=8)
    out = tmp_path / "truth"
    manifest = save_truth(sc, tr, str(out))
    names = sorted(os.listdir(out))
    assert names == ["front.exr", "manifest.json", "preview.png", "side.exr"]
    for i, lt in enumerate(tr.lights):
        img, header = imageio.read_exr(str(out / f"{lt}.exr"))
        assert img.shape == (12, 16, 4)
        np.testing.assert_array_equal(img[..., :3], tr.images[i])
        np.testing.assert_array_equal(img[..., 3], tr.alpha)
        assert header["difftrans_light"] == lt and header["difftrans_scene"] == sc.hash()
    prev = np.asarray(Image.open(out / "preview.png"))
    assert prev.shape == (12, 16 * 2, 3) and prev.max() > 0
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk == json.loads(json.dumps(manifest))
    assert on_disk["lights"] == ["front", "side"] and on_disk["files"] == ["front.exr", "side.exr"]
    assert on_disk["spp"] == 8 and on_disk["resolution"] == [16, 12]
    assert on_disk["scene_hash"] == sc.hash()
    assert not [p for p in out.iterdir() if p.name.startswith(".tmp")]


def test_cli_render(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(["render", "skin_sphere", "--out", str(out), "--spp", "4", "--res", "12", "12"]) == 0
    sc = load_scene("skin_sphere")
    exrs = sorted(p.name for p in out.glob("*.exr"))
    assert exrs == sorted(f"{lt.name}.exr" for lt in sc.lights)
    assert (out / "preview.png").is_file() and (out / "manifest.json").is_file()
    assert "wrote 8 EXR files" in capsys.readouterr().out
    img, _ = imageio.read_exr(str(out / "ring0.exr"))
    assert img.shape == (12, 12, 4) and img[..., :3].max() > 0


def test_cli_render_bad_scene_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["render", "no_such_scene", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    assert "unknown preset" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
