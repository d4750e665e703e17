"""The exported GLSL rendered by a real GL driver (moderngl, headless EGL; Mesa llvmpipe here)
on the JAX model's own G-buffer, light maps and light matches the JAX image for every model.

Tolerances are relative to the image maximum. Float (EXR) tables on llvmpipe agree to ~5e-7
(point/directional) and ~2e-5 (spot: the GPU's atan in the penumbra); 16-bit PNG tables add at
most half a quantum (7.6e-6 of the table's scale); both stay far under 1e-4, while a half-texel
offset, a flipped map, a wrong scale or a wrong constant is ≥ 1e-2. Texture-space diffusion is
checked twice: the final lookup with the JAX model's own blurred light map (tolerance as above),
and the exported blur run as GL passes, which reproduces the NumPy reference of its taps to float
precision and, with kernels wider than 1.5 texels, the JAX FFT blur to ~2e-5."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from difftrans.export.gl import gl_available
from tests.export import export_fixtures as X  # noqa: E402

moderngl = pytest.importorskip("moderngl")




pytestmark = pytest.mark.skipif(not gl_available()[0], reason="no headless EGL/GL 3.3 driver")

TOL = 1e-4
HAS_TABLES = set(X.labels_where(X.has_tables))
CASES = ([(label, "point", "exr") for label in X.CONFIGS]
         + [(label, "point", "png") for label in X.CONFIGS if label in HAS_TABLES]
         + [(label, kind, "exr") for label in X.LIGHT_KIND_CONFIGS for kind in ("spot", "directional")])


def _check(label, kind="point", textures="exr", **kw):
    from difftrans.export.glcheck import check_model

    sc = X.scene_for(label, kind)
    return check_model(X.loaded(label, sc), X.inputs(label, sc), 0, textures=textures, label=label, **kw)


@pytest.mark.parametrize("label,kind,textures", CASES)
def test_gl_matches_jax(label, kind, textures):
    r = _check(label, kind, textures)
    assert r.image_max > 0
    assert r.excluded <= 0.02 * r.pixels  # shadow-test ties may not hide a real difference
    assert r.max_rel < TOL, r.row()
    assert r.mean_rel < TOL / 10, r.row()
    if label == "depthmap_burley_exact":
        # the fit used ray-cast thickness; the shader (a game) has the depth map: the reference
        # is the same parameters with the map, and the technique's sampling error is reported
        assert "reference" in r.extra and r.extra["thickness_source_max_rel"] > 0


def test_gl_check_detects_a_wrong_constant():
    """The comparison can fail: a shader exported from 5 % different wrap values is far outside
    the tolerance against the JAX image of the original parameters."""
    from difftrans.export import parse_params
    from difftrans.export.glcheck import check_model

    good = X.loaded("wrap")
    doc = X.document("wrap")
    doc["params"]["wrap.wrap"] = (np.asarray(doc["params"]["wrap.wrap"]) * 1.05).tolist()
    bad = parse_params(doc)
    inp = X.inputs("wrap", "skin_sphere")
    r = check_model(bad, inp, 0, keep_images=True)
    assert r.max_rel < TOL  # the GL image matches the JAX image of its own parameters ...
    ref = np.asarray(good.model(good.params, inp.buffers, X.light0(inp)))
    assert np.abs(r.gl - ref).max() / ref.max() > 10 * TOL  # ... and not those of others


@pytest.mark.parametrize("label", X.labels_where(lambda t: t.spec.gl(t).texture_space))
def test_tsd_blur_passes_in_gl(label):
    """The exported texture-space passes as GL passes: texel irradiance and the separable blur
    reproduce the NumPy reference of the taps; the whole chain stays close to JAX (the fitted
    widths here are sub-texel, where sampled taps and the FFT's band-limited kernel differ)."""
    r = _check(label, tsd_blur="gl")
    assert r.extra["texel_irradiance_max_rel"] < TOL
    assert r.extra["blur_gl_vs_taps_max_rel"] < 1e-5
    assert r.extra["taps_vs_jax_max_rel"] < 0.1
    assert r.max_rel < 0.05, r.row()


@pytest.mark.parametrize("opts,update", [
    ({"kernel": "gauss", "stretch": False}, {"sigma": [2.0, 1.6, 1.2]}),
    ({"kernel": "gaussians", "n_gauss": 2, "stretch": False, "edge": "normalize"},
     {"variances": [1.5, 6.0], "weights": [[0.3, 0.5, 0.8], [0.7, 0.5, 0.2]]}),
])
def test_tsd_gl_blur_matches_jax_fft_for_wide_kernels(opts, update):
    """Kernels wider than 1.5 texels: the GL blur passes reproduce the JAX FFT blur (exact
    separable Gaussians), so the full GL chain matches the JAX image."""
    from difftrans.export import params_document_for, parse_params
    from difftrans.export.glcheck import check_model
    from difftrans.passes import PassOptions, build_inputs
    from difftrans.render.model import prior_from_scene
    from difftrans.render.registry import make_model

    sc = X.scene("skin_sphere")
    prior = prior_from_scene(sc)
    model = make_model("tsd", prior, **opts)
    p = model.init(prior)
    p = {"tsd": p["tsd"]._replace(**{k: jnp.asarray(v, jnp.float32) for k, v in update.items()})}
    lp = parse_params(params_document_for(model, p))
    inp = build_inputs(sc, model.passes, PassOptions(**X.PASS_KW))
    r = check_model(lp, inp, 0, tsd_blur="gl")
    assert r.extra["taps_vs_jax_sigma_texels_min"] > 1.5
    assert r.extra["taps_vs_jax_max_rel"] < 1e-4
    assert r.max_rel < 1e-4, r.row()
