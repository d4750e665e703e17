"""Round trip: exported tables (16-bit PNG and float EXR) and constants re-imported into the JAX
model give the original image — exactly from the EXRs, within the PNG quantisation from the PNGs;
a real ``params.json`` layout survives load -> export -> reimport; the 16-bit PNG codec."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from difftrans.export import (  # noqa: E402
    export,
    export_loaded,
    load_params,
    model_luts,
    read_png16,
    read_texture,
    reimport,
)
from difftrans.export.textures import PNG16_MAX  # noqa: E402
from tests.export import export_fixtures as X  # noqa: E402

#: every export configuration
LABELS = list(X.CONFIGS)


@pytest.mark.parametrize("label", LABELS)
def test_reimport_gives_the_same_image(label, tmp_path):
    lp = X.loaded(label)
    sc = X.scene_for(label)
    inp = X.inputs(label, sc)
    light = X.light0(inp)
    ref = np.asarray(lp.model(lp.params, inp.buffers, light), np.float64)
    scale = float(np.abs(ref).max())
    assert scale > 0
    export_loaded(lp, "textures", tmp_path)
    luts = model_luts(lp)
    for source, tol in (("exr", 1e-6), ("png", 3e-5)):  # png: two 16-bit quanta of the image max
        model, params, tables = reimport(str(tmp_path), source)
        assert model == lp.model
        aux = model.prepare(params, inp.buffers) | tables
        img = np.asarray(model(params, inp.buffers, light, aux), np.float64)
        assert np.abs(img - ref).max() / scale <= tol, source
        # table level: PNG texels within half a quantum of the scale, EXR texels exact
        man = json.loads((tmp_path / "textures.json").read_text())
        for lut, e in zip(luts, man["textures"], strict=True):
            got = read_texture(str(tmp_path), e, source)
            # (+ a few float32 roundings of the decode png / 65535 * scale)
            bound = 0.0 if source == "exr" else (0.5 / PNG16_MAX + 4 * 2.0**-23) * e["scale"]
            assert np.abs(got - lut.data).max() <= bound


def test_png_quantisation_is_what_limits_the_round_trip(tmp_path):
    """The PNG test can fail: with 8-bit instead of 16-bit tables the image is far off."""
    lp = X.loaded("wrap_baked")
    inp = X.inputs("wrap_baked", "skin_sphere")
    light = X.light0(inp)
    ref = np.asarray(lp.model(lp.params, inp.buffers, light))
    export_loaded(lp, "textures", tmp_path)
    model, params, _ = reimport(str(tmp_path), "png")
    ramp8 = np.round(np.asarray(params["wrap"].ramp) / model_luts(lp)[0].scale * 255) / 255 * model_luts(lp)[0].scale
    p8 = {"wrap": params["wrap"]._replace(ramp=ramp8.astype(np.float32))}
    img8 = np.asarray(model(p8, inp.buffers, light))
    assert np.abs(img8 - ref).max() / ref.max() > 3e-4


def test_profile_lut_is_the_models_own_table(tmp_path):
    """The computed pre-integrated table equals the JAX model's prepare() output."""
    lp = X.loaded("preintegrated")
    (lut,) = model_luts(lp)
    assert lut.source == "computed"
    table = np.asarray(lp.model.prepare(lp.params, None)["preintegrated"])
    np.testing.assert_array_equal(lut.table(), table)
    assert lut.width == table.shape[0] and lut.height == table.shape[1]  # u = n.l, v = curvature


def test_real_params_file_round_trip(tmp_path):
    """A params.json on disk in the fit's layout: load, export every format, re-import."""
    doc = X.document("depthmap_ramp")
    doc["versions"] = {"difftrans": "0.1.0"}
    path = X.write_document(doc, tmp_path)
    lp = load_params(path)
    out = tmp_path / "out"
    written = []
    for fmt in ("glsl", "hlsl", "textures", "json"):
        written += export(path, fmt, str(out))
    names = {Path(p).name for p in written}
    assert {"difftrans_depthmap.glsl", "glsl.json", "difftrans_depthmap.hlsl", "hlsl.json",
            "transmission_ramp.linear16.png", "transmission_ramp.linear.exr", "textures.json",
            "engine.json"} == names
    # and the output record (difftrans-outputs.json: one entry per format)
    assert sorted(p.name for p in out.iterdir()) == sorted(names | {"difftrans-outputs.json"})
    model, params, tables = reimport(str(out), "exr")
    assert not tables
    for t in model.terms:
        for f in params[t.name]._fields:
            np.testing.assert_array_equal(np.asarray(getattr(params[t.name], f)),
                                          np.asarray(getattr(lp.params[t.name], f)))


def test_png16_codec(tmp_path):
    from difftrans import imageio

    rng = np.random.default_rng(0)
    img = rng.integers(0, PNG16_MAX + 1, (5, 7, 3)).astype(np.uint16)
    p = imageio.write_png(str(tmp_path / "a.png"), img)
    np.testing.assert_array_equal(read_png16(p), img)
    from PIL import Image

    Image.fromarray(np.zeros((2, 2, 3), np.uint8)).save(tmp_path / "b.png")
    with pytest.raises(ValueError, match="16-bit"):
        read_png16(str(tmp_path / "b.png"))
