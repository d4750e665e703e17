"""The render/pass cache: hits, misses on every input that changes an image, recovery from bad
entries, atomic writes, and nothing cached for bad input."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from difftrans import cache as cache_mod
from difftrans import imageio
from difftrans.cache import ArrayCache, ImageCache, cache_root, make_key
from difftrans.errors import InputError
from difftrans.materials import preset
from difftrans.scene import SceneError, scene_from_dict
from difftrans.truth import render as truth_render
from difftrans.truth.render import _partial_key, render_key, render_light, render_truth, stream_key


def _scene(res=(12, 12), material=None):
    return scene_from_dict({
        "mesh": {"shape": "sphere", "radius": 10.0, "subdivisions": 2},
        "material": material or {"preset": "skin1"},
        "camera": {"origin": [0.0, 0.0, 60.0], "fov": 30.0, "resolution": list(res)},
        "lights": [{"name": "a", "position": [0.0, 20.0, 60.0], "intensity": 3000.0}],
    })


def _partial_entry(sc, lt, spp, seed=0, layer="full"):
    """Key of the partial-pass EXR that holds a render of spp < PASS_SPP samples."""
    return _partial_key(stream_key(sc, lt, seed, layer), 0, spp)


def _files(root):
    return sorted(os.path.relpath(os.path.join(d, f), root)
                  for d, _, fs in os.walk(root) for f in fs)


def _temp_files(root):
    return [f for f in _files(root) if os.path.basename(f).startswith(".tmp")]


def test_cache_root_follows_env(fresh_cache):
    assert cache_root() == str(fresh_cache) and fresh_cache.is_dir()


def test_make_key_is_stable_and_order_free():
    assert make_key(a=1, b=[1, 2]) == make_key(b=[1, 2], a=1)
    assert make_key(a=1) != make_key(a=2) != make_key(a=1, b=None)
    assert len(make_key(a=1)) == 32


def test_hit_returns_the_same_image(fresh_cache):
    sc = _scene()
    img, meta, hit = render_light(sc, sc.lights[0], 4, seed=0)
    assert not hit and meta["spp"] == 4 and meta["seconds"] > 0
    img2, meta2, hit2 = render_light(sc, sc.lights[0], 4, seed=0)
    assert hit2
    np.testing.assert_array_equal(img2, img)
    assert meta2 == meta
    # the light's name is not part of the key (same light, same image)
    img3, _, hit3 = render_light(sc, sc.lights[0].scaled(1.0, name="renamed"), 4, seed=0)
    assert hit3
    tr = render_truth(sc, spp=4)
    assert tr.cached.tolist() == [True] and tr.seconds.tolist() == [0.0]
    assert _temp_files(fresh_cache) == []


@pytest.mark.parametrize("change", ["spp", "seed", "intensity", "position", "material", "resolution",
                                    "layer"])
def test_miss_on_any_changed_input(fresh_cache, change):
    sc = _scene()
    lt = sc.lights[0]
    base, _, _ = render_light(sc, lt, 4, seed=0)
    kw = {"spp": 4, "seed": 0, "layer": "full"}
    if change == "spp":
        kw["spp"] = 5
    elif change == "seed":
        kw["seed"] = 1
    elif change == "intensity":
        lt = lt.scaled(2.0)
    elif change == "position":
        from dataclasses import replace
        lt = replace(lt, position=(0.0, 21.0, 60.0))
    elif change == "material":
        sc = sc.with_material(preset("skin2"))
    elif change == "resolution":
        sc = sc.with_resolution(13, 12)
    else:
        kw["layer"] = "no_volume"
    img, _, hit = render_light(sc, lt, kw["spp"], seed=kw["seed"], layer=kw["layer"])
    assert not hit
    if change == "intensity":  # re-rendered, not rescaled from the cache
        np.testing.assert_allclose(img[..., :3], 2 * base[..., :3], rtol=1e-5, atol=1e-7)
    elif change != "resolution":
        assert not np.array_equal(img, base)
    keys = {render_key(_scene(), _scene().lights[0], 4, 0, "full"),
            render_key(sc, lt, kw["spp"], kw["seed"], kw["layer"])}
    assert len(keys) == 2
    assert len([f for f in _files(fresh_cache) if f.endswith(".exr")]) == 2


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty", "foreign", "nan", "shape"])
def test_bad_entry_is_rerendered_never_returned(fresh_cache, damage):
    sc = _scene()
    lt = sc.lights[0]
    good, _, _ = render_light(sc, lt, 4, seed=0)
    cache = ImageCache("truth")
    key = _partial_entry(sc, lt, 4)
    path = cache.path(key)
    assert os.path.isfile(path)
    if damage == "truncate":
        size = os.path.getsize(path)
        with open(path, "r+b") as f:
            f.truncate(size // 2)
    elif damage == "garbage":
        with open(path, "wb") as f:
            f.write(os.urandom(600))
    elif damage == "empty":
        open(path, "wb").close()
    elif damage == "foreign":  # a valid EXR of another key under this name
        imageio.write_exr(path, np.ones((12, 12, 4), np.float32), {"difftrans_key": "0" * 32})
    elif damage == "nan":  # the right key but non-finite pixels
        bad = good.copy()
        bad[3, 3, 1] = np.nan
        imageio.write_exr(path, bad, {"difftrans_key": key})
    else:  # the right key, the wrong shape
        imageio.write_exr(path, good[:6], {"difftrans_key": key})
    assert cache.get(key, shape=(12, 12, 4)) is None
    assert not os.path.exists(path)  # the bad entry is removed
    img, _, hit = render_light(sc, lt, 4, seed=0)
    assert not hit
    np.testing.assert_allclose(img, good, rtol=1e-6, atol=1e-7)
    again, _, hit = render_light(sc, lt, 4, seed=0)
    assert hit and np.array_equal(again, img)


def test_image_cache_refuses_non_finite(fresh_cache):
    c = ImageCache("x")
    with pytest.raises(ValueError, match="non-finite"):
        c.put("ab" * 16, np.full((2, 2, 3), np.inf))
    assert _files(fresh_cache) == []


def test_array_cache_round_trip_and_recovery(fresh_cache):
    c = ArrayCache("passes")
    key = make_key(kind="t")
    arrays = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.array([1, 2], np.int32)}
    c.put(key, arrays)
    got = c.get(key)
    assert set(got) == {"a", "b"}
    for k in arrays:
        np.testing.assert_array_equal(got[k], arrays[k])
        assert got[k].dtype == arrays[k].dtype
    path = c.path(key)
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) // 2)
    assert c.get(key) is None and not os.path.exists(path)
    # an entry stored under another key's name is a miss
    c.put(key, arrays)
    other = make_key(kind="u")
    os.makedirs(os.path.dirname(c.path(other)), exist_ok=True)
    shutil.copy(c.path(key), c.path(other))
    assert c.get(other) is None and c.get(key) is not None
    assert _temp_files(fresh_cache) == []


def test_bad_scene_writes_nothing(fresh_cache):
    # invalid before the mesh is built: nothing at all is written
    with pytest.raises(SceneError):
        scene_from_dict({"mesh": {"shape": "sphere"}, "lights": [], "materail": {}})
    with pytest.raises(SceneError):
        scene_from_dict({"mesh": {"path": str(fresh_cache.parent / "missing.obj")},
                         "lights": [{"position": [0, 0, 50]}]})
    assert _files(fresh_cache) == []
    # invalid after the mesh is parsed (a light inside it): at most the mesh's UV atlas is cached
    # (content-addressed by the mesh alone, so valid for any scene using it); no render, no pass
    with pytest.raises(SceneError, match="inside"):
        scene_from_dict({"mesh": {"shape": "sphere", "radius": 10.0, "subdivisions": 2},
                         "lights": [{"position": [0.0, 0.0, 1.0]}]})
    assert all(f.startswith("atlas" + os.sep) for f in _files(fresh_cache))
    sc = _scene()
    before = _files(fresh_cache)
    assert all(f.startswith("atlas" + os.sep) for f in before)
    # bad render requests fail before anything is rendered or cached
    with pytest.raises(ValueError):
        render_truth(sc, spp=0)
    with pytest.raises(InputError, match="nobody"):
        render_truth(sc, ["nobody"], spp=4)
    with pytest.raises(ValueError):
        render_light(sc, sc.lights[0], 4, layer="bogus")
    assert _files(fresh_cache) == before


def test_failed_render_leaves_no_entry(fresh_cache, monkeypatch):
    sc = _scene()
    before = _files(fresh_cache)

    def broken(*a, **k):
        raise RuntimeError("renderer crashed")

    monkeypatch.setattr(truth_render._Renderer, "render_pass", broken)
    with pytest.raises(RuntimeError, match="crashed"):
        render_light(sc, sc.lights[0], 4)
    assert _files(fresh_cache) == before  # no truth entry, no temporary


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "out" / "img.exr"

    def half_then_crash(tmp):
        with open(tmp, "wb") as f:
            f.write(b"partial")
        raise KeyboardInterrupt  # even an interrupt leaves nothing behind

    with pytest.raises(KeyboardInterrupt):
        imageio.atomic_write(str(target), half_then_crash)
    assert not target.exists()
    assert os.listdir(tmp_path / "out") == []
    # a successful write replaces the file in one step and leaves no temporary
    imageio.write_exr(str(target), np.zeros((2, 2, 3), np.float32))
    imageio.write_exr(str(target), np.ones((2, 2, 3), np.float32), {"k": "v"})
    img, header = imageio.read_exr(str(target))
    assert img.shape == (2, 2, 3) and img.min() == 1.0 and header["k"] == "v"
    assert os.listdir(tmp_path / "out") == ["img.exr"]


def test_renders_leave_no_temp_files(fresh_cache):
    sc = _scene()
    render_truth(sc, spp=2)
    render_truth(sc, spp=3, seed=5)
    assert _temp_files(fresh_cache) == []
    exrs = [f for f in _files(fresh_cache) if f.endswith(".exr")]
    assert len(exrs) == 2 and all(f.startswith("truth") for f in exrs)


def test_render_version_is_part_of_every_key(monkeypatch):
    k1 = make_key(a=1)
    monkeypatch.setattr(cache_mod, "RENDER_VERSION", cache_mod.RENDER_VERSION + 1)
    assert make_key(a=1) != k1


# ---- image files -------------------------------------------------------------------------

@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_exr_round_trip(tmp_path, channels):
    img = np.random.default_rng(channels).normal(size=(5, 7, channels)).astype(np.float32)
    path = imageio.write_exr(str(tmp_path / "x.exr"), img, {"note": "hello"})
    back, header = imageio.read_exr(path)
    np.testing.assert_array_equal(back, img)  # every channel, in order
    assert header["note"] == "hello"
    if channels == 1:
        back2, _ = imageio.read_exr(imageio.write_exr(str(tmp_path / "y.exr"), img[..., 0]))
        np.testing.assert_array_equal(back2, img)  # [H, W] is written as one channel
    with pytest.raises(ValueError, match="expected"):
        imageio.write_exr(str(tmp_path / "z.exr"), np.zeros((2, 2, 5)))
    assert not (tmp_path / "z.exr").exists()


def test_png_writers(tmp_path):
    import struct
    import zlib

    from PIL import Image

    rgb = np.random.default_rng(0).integers(0, 256, (4, 6, 3)).astype(np.uint8)
    imageio.write_png(str(tmp_path / "a.png"), rgb)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "a.png")), rgb)
    f = np.array([[[0.0, 0.5, 1.0]], [[2.0, -1.0, 0.25]]], np.float32)  # floats: clipped to [0, 1]
    imageio.write_png(str(tmp_path / "f.png"), f)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "f.png")),
                                  [[[0, 128, 255]], [[255, 0, 64]]])
    # 16-bit: decode the (unfiltered) IDAT by hand
    deep = np.random.default_rng(1).integers(0, 65536, (3, 5, 3)).astype(np.uint16)
    imageio.write_png(str(tmp_path / "d.png"), deep)
    raw = (tmp_path / "d.png").read_bytes()
    i = raw.index(b"IHDR")
    w, h, bits, ctype = struct.unpack(">IIBB", raw[i + 4:i + 14])
    assert (w, h, bits, ctype) == (5, 3, 16, 2)
    i = raw.index(b"IDAT")
    data = zlib.decompress(raw[i + 4:i + 4 + struct.unpack(">I", raw[i - 4:i])[0]])
    stride = 1 + 5 * 3 * 2
    rows = [np.frombuffer(data[r * stride + 1:(r + 1) * stride], ">u2") for r in range(3)]
    np.testing.assert_array_equal(np.stack(rows).reshape(3, 5, 3), deep)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".tmp")] == []


def test_tonemap_and_srgb():
    np.testing.assert_allclose(imageio.srgb_encode(np.array([0.0, 0.0031308, 0.5, 1.0, 2.0])),
                               [0.0, 0.04045, 0.735357, 1.0, 1.0], atol=1e-5)
    img = np.zeros((10, 10, 3), np.float32)
    img[:5] = 2.0
    img[5:, :5] = 0.5
    out = imageio.tonemap(img)  # default exposure: the 99th percentile of non-zero pixels → 1
    assert out.dtype == np.uint8 and out.shape == (10, 10, 3)
    assert out[0, 0].tolist() == [255, 255, 255] and out[9, 9].tolist() == [0, 0, 0]
    assert out[9, 0, 0] == round(255 * imageio.srgb_encode(np.array(0.25)).item())
    assert imageio.tonemap(img, exposure=0.25)[0, 0, 0] == round(255 * 0.735357)
    fc = imageio.false_colour(np.arange(6.0).reshape(2, 3), mask=np.array([[1, 1, 1], [0, 1, 1]]))
    assert fc.shape == (2, 3, 3) and fc[1, 0].tolist() == [0, 0, 0] and fc[0, 0].any()
