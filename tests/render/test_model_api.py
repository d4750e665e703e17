"""The model API: declared passes, parameter counts, the registry's validation, random starts,
equality/hashing (models are static jit arguments) and the options round trip."""

from __future__ import annotations

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from difftrans.materials import preset  # noqa: E402
from difftrans.passes import PASSES  # noqa: E402
from difftrans.render.constraints import Constraint, count_params  # noqa: E402
from difftrans.render.model import Prior  # noqa: E402
from difftrans.render.registry import MODEL_NAMES, make_model, model_options  # noqa: E402
from tests.render import model_fixtures as F  # noqa: E402

EXPECTED_PASSES = {
    "lambert": {"screen", "shadow_map"},
    "wrap_energy_shadow": {"screen", "shadow_map"},
    "wrap_baked": {"screen"},
    "depthmap_ramp": {"screen", "depth_map"},
    "depthmap_exp_fresnel": {"screen", "depth_map"},
    "depthmap_burley_exact": {"screen", "exact"},
    "fog": {"screen", "view_thickness", "backdrop"},
    "fog_ramp": {"screen", "view_thickness", "backdrop"},
    "fog_ramp_add": {"screen", "view_thickness", "backdrop"},
    "tsd": {"screen", "uv", "shadow_map"},
    "tsd_gaussians_norm": {"screen", "uv", "shadow_map"},
    "tsd_burley_none": {"screen", "uv"},
    "tsd_chart": {"screen", "uv"},
    "combined": {"screen", "uv", "shadow_map", "depth_map"},
    "preintegrated": {"screen", "curvature"},
    "preintegrated_gaussians": {"screen", "curvature", "shadow_map"},
    "preintegrated_grid": {"screen", "curvature"},
    "lut_monotone": {"screen", "shadow_map"},
    "lut_poly": {"screen"},
    "lut_thick": {"screen", "depth_map"},
    "ssss": {"screen", "shadow_map"},
    "ssss_burley": {"screen"},
    "transmittance_skin": {"screen", "shadow_map", "depth_map"},
    "transmittance_fitted_nearest": {"screen", "depth_map"},
    "transmittance_hdrp_thick": {"screen", "shadow_map", "depth_map", "local_thickness"},
    "transmittance_hdrp_thin": {"screen", "local_thickness"},
    "localthickness": {"screen", "shadow_map", "local_thickness"},
    "localthickness_talk": {"screen", "shadow_map", "local_thickness"},
    "filament": {"screen", "shadow_map"},
    "filament_map": {"screen", "depth_map"},
    "twosided": {"screen", "shadow_map"},
    "tsd_tsm": {"screen", "uv", "shadow_map", "depth_map"},
    "tsd_tsm_gaussians": {"screen", "uv", "depth_map"},
    "learned": {"screen", "uv", "shadow_map", "depth_map", "curvature"},
    "learned_small": {"screen", "uv", "depth_map", "curvature"},
    "marched": {"screen", "shadow_map", "depth_map", "view_thickness"},
    "marched_small": {"screen", "depth_map"},
    "painted_layers": {"screen", "depth_map"},
}

# scalars: albedo/wrap 3 each, ramps K×3, N Gaussians: N variances + N×3 weights
EXPECTED_N = {
    "lambert": 3, "wrap_energy_shadow": 6, "wrap_baked": 9 * 3,
    "depthmap_ramp": 6 + 8 * 3, "depthmap_exp_fresnel": 3 + 6, "depthmap_burley_exact": 6 + 6,
    "fog": 6, "fog_ramp": 2 * 6 * 3, "fog_ramp_add": 5 * 3,
    "tsd": 9, "tsd_gaussians_norm": 3 + 3 + 9 + 3, "tsd_burley_none": 6, "tsd_chart": 9, "combined": 9 + 8 * 3,
    "preintegrated": 6, "preintegrated_gaussians": 3 + 2 + 6, "preintegrated_grid": 6 * 3 * 3,
    # view-dependent tables: K_nl × K_vl (× slices) × 3; poly: K_nl × (degree + 1) × 3
    "lut_monotone": 6 * 2 * 3, "lut_poly": 6 * 3 * 3, "lut_thick": 5 * 2 * 2 * 3,
    # albedo, strength, falloff (or Burley d) per channel, one width
    "ssss": 3 + 3 + 3 + 1, "ssss_burley": 3 + 3 + 3 + 1,
    # front albedo (+ wrap); translucency + tint, or + 6x3 weights; HDRP tint, d, remap (min, max);
    # Frostbite distortion, power, scale, ambient per channel (or one each + albedo)
    "transmittance_skin": 3 + 1 + 3, "transmittance_fitted_nearest": 6 + 1 + 6 * 3,
    "transmittance_hdrp_thick": 3 + 3 + 3 + 2, "transmittance_hdrp_thin": 3 + 3 + 3 + 2,
    "localthickness": 3 + 4 * 3, "localthickness_talk": 6 + 4 + 3,
    # Filament: baseColor, subsurfaceColor, power, thickness (or its range); two-sided: albedo,
    # wrap, transmission colour; TSD + TSM: tsd's parameters + transmission and falloff per channel
    "filament": 3 + 3 + 1 + 1, "filament_map": 3 + 3 + 1 + 1,
    "twosided": 9,
    "tsd_tsm": 9 + 6, "tsd_tsm_gaussians": 3 + 2 + 6 + 6,
    # learned: F = 6 + 3K features, W units, D layers, (K + 3)·3 outputs, the falloff [3]
    "learned": 18 * 32 + 32 + 32 * 32 + 32 + 32 * 21 + 21 + 3,
    "learned_small": 12 * 4 + 4 + 4 * 15 + 15 + 3,
    # marched: front albedo (+ wrap), sigma_t and albedo per channel (+ one g)
    "marched": 3 + 3 + 3 + 1, "marched_small": 6 + 3 + 3,
    # painted: wrap (6) + per layer a 4-texel ramp (12), a 3² density map (9) and tint map (27)
    "painted_layers": 6 + 2 * (4 * 3 + 9 + 27),
}


def test_registry_names():
    assert MODEL_NAMES == ("lambert", "wrap", "depthmap", "fog", "tsd", "combined", "preintegrated",
                           "lut", "transmittance", "localthickness", "ssss", "filament",
                           "twosided", "tsd_tsm", "learned", "marched", "painted")
    assert set(EXPECTED_PASSES) == set(F.CONFIGS) == set(EXPECTED_N)
    assert {F.CONFIGS[c][0] for c in F.CONFIGS} == set(MODEL_NAMES)


@pytest.mark.parametrize("config", list(F.CONFIGS))
def test_declared_passes_and_parameter_count(config):
    m = F.make(config)
    assert m.passes == frozenset(EXPECTED_PASSES[config])
    assert m.passes <= PASSES
    init = m.init(F.PRIOR)
    assert m.n_params(F.PRIOR) == count_params(init) == EXPECTED_N[config]
    assert m.n_params() == EXPECTED_N[config]  # the default prior
    assert sum(int(np.size(x)) for x in jax.tree.leaves(init)) == EXPECTED_N[config]
    # the constraints mirror the parameters leaf by leaf
    assert jax.tree.structure(m.constraints, is_leaf=lambda c: isinstance(c, Constraint)) == \
        jax.tree.structure(init)
    assert all(isinstance(c, Constraint) for c in
               jax.tree.leaves(m.constraints, is_leaf=lambda c: isinstance(c, Constraint)))
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(init))
    d = m.describe()
    assert d["name"] == F.CONFIGS[config][0] and d["passes"] == sorted(m.passes)


def test_mix_off_counts_no_parameter():
    on = make_model("tsd", F.PRIOR)
    off = make_model("tsd", F.PRIOR, mix=False)
    assert on.n_params(F.PRIOR) - off.n_params(F.PRIOR) == 3


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_builds_with_defaults(name):
    for m in (make_model(name), make_model(name, F.PRIOR)):
        assert m.name == name and m.passes >= {"screen"} and m.n_params(F.PRIOR) > 0
        assert m.over_backdrop == (name == "fog")


def test_unknown_model_is_an_error_naming_it():
    with pytest.raises(ValueError, match="'sss'") as e:
        make_model("sss", F.PRIOR)
    assert "lambert" in str(e.value)  # and it lists the choices


@pytest.mark.parametrize("name,bad", [("lambert", {"wrap": 0.5}), ("wrap", {"kernel": "gauss"}),
                                      ("depthmap", {"edge": "dilate", "colour": 1}),
                                      ("fog", {"profile": "exp"}), ("tsd", {"front": "wrap"}),
                                      ("combined", {"form": "ramp"}),
                                      ("preintegrated", {"variant": "energy"})])
def test_unknown_options_are_errors_naming_them(name, bad):
    with pytest.raises(ValueError) as e:
        make_model(name, F.PRIOR, **bad)
    for k in bad:
        assert k in str(e.value)
    assert name in str(e.value)


@pytest.mark.parametrize("name,opts,word", [
    ("wrap", {"variant": "smooth"}, "smooth"), ("wrap", {"variant": "baked", "ramp_size": 1}, "ramp_size"),
    ("depthmap", {"front": "phong"}, "phong"), ("depthmap", {"profile": "gauss"}, "gauss"),
    ("depthmap", {"thickness": "guess"}, "guess"), ("depthmap", {"filtering": "cubic"}, "cubic"),
    ("depthmap", {"ramp_size": 0}, "ramp_size"),
    ("fog", {"form": "exp"}, "exp"), ("fog", {"form": "ramp", "ramp_size": 0}, "ramp_size"),
    ("tsd", {"kernel": "box"}, "box"), ("tsd", {"edge": "wrap"}, "wrap"),
    ("tsd", {"kernel": "gaussians", "n_gauss": 0}, "n_gauss"), ("tsd", {"levels": 1}, "levels"),
    ("combined", {"edge": "mirror"}, "mirror"),
    ("preintegrated", {"lut": "table"}, "table"), ("preintegrated", {"kernel": "gauss"}, "gauss")])
def test_invalid_option_values_are_errors_at_construction(name, opts, word):
    with pytest.raises(ValueError, match=word):
        make_model(name, F.PRIOR, **opts)


def test_single_level_without_stretch_is_fine():
    m = make_model("tsd", F.PRIOR, levels=1, stretch=False)
    assert m.terms[0].options["levels"] == 1


# one configuration per kind of constraint (random_init itself is model-independent): Unit,
# MonotoneIncreasing, MonotoneDecreasing (plain / unit), Simplex, Positive floors, an empty leaf
@pytest.mark.parametrize("config", ["wrap_baked", "depthmap_ramp", "fog_ramp", "tsd_gaussians_norm",
                                    "tsd_burley_none", "preintegrated_grid"])
def test_random_init_is_reproducible_and_valid(config):
    m = F.make(config)
    k = jax.random.key(42)
    a = m.random_init(k, F.PRIOR, 0.5)
    b = m.random_init(k, F.PRIOR, 0.5)
    c = m.random_init(jax.random.key(43), F.PRIOR, 0.5)
    assert jax.tree.structure(a) == jax.tree.structure(m.init(F.PRIOR))
    for x, y, z in zip(jax.tree.leaves(a), jax.tree.leaves(b), jax.tree.leaves(c), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert x.size == 0 or not np.array_equal(np.asarray(x), np.asarray(z))
        assert np.all(np.isfinite(np.asarray(x)))
    # scale 0 is the initial guess (up to the transforms' round trip)
    z = m.random_init(k, F.PRIOR, 0.0)
    for x, y in zip(jax.tree.leaves(z), jax.tree.leaves(m.init(F.PRIOR)), strict=True):
        # (flat ramp steps come back as steps of 1e-6: the inverse clamps steps to > 0)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-3, atol=2e-5)


def test_equal_models_hash_equal_and_differ_by_any_option():
    a, b = make_model("tsd", F.PRIOR, kernel="burley"), make_model("tsd", F.PRIOR, kernel="burley")
    assert a == b and hash(a) == hash(b)
    assert a != make_model("tsd", F.PRIOR, kernel="burley", edge="none")
    assert a != make_model("tsd", F.PRIOR)
    assert make_model("lambert") != make_model("wrap")


def test_models_built_from_different_priors_are_different_static_arguments():
    """The prior sets defaults (ramp span t_max, kappa_max) that change the traced function: two
    such models must not compare equal, or a jit cache keyed on the model reuses the wrong one."""
    small = Prior(preset("skin1"), radius=5.0, thickness_scale=10.0)
    for name in ("preintegrated", "depthmap", "fog", "combined"):
        a, b = make_model(name, F.PRIOR), make_model(name, small)
        assert a != b, name
    a, b = make_model("preintegrated", F.PRIOR), make_model("preintegrated", small)
    assert a.terms[0].options["kappa_max"] != b.terms[0].options["kappa_max"]
    f = jax.jit(lambda model, x: x * model.terms[0].options["kappa_max"], static_argnums=0)
    assert float(f(a, 1.0)) != float(f(b, 1.0))


@pytest.mark.parametrize("config", list(F.CONFIGS))
def test_options_round_trip_rebuilds_the_model(config):
    """make_model(name, **model.options) without the prior rebuilds the same model (what a saved
    fit needs), including the defaults the prior set."""
    m = F.make(config, Prior(preset("marble"), radius=7.0, thickness_scale=14.0))
    again = make_model(m.name, **m.options)
    assert again == m
    assert [t.options for t in again.terms] == [t.options for t in m.terms]
    assert set(m.options) <= model_options(m.name) | {"t_max"}
