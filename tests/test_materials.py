"""Materials: the Jensen et al. 2001 table, the Mitsuba conversion and input validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from difftrans.materials import JENSEN_PRESETS, Material, preset, preset_names

# Jensen, Marschner, Levoy, Hanrahan 2001, Fig. 5: σs′ RGB mm⁻¹, σa RGB mm⁻¹, η.
PUBLISHED = {
    "skin1": ((0.74, 0.88, 1.01), (0.032, 0.17, 0.48), 1.3),
    "skin2": ((1.09, 1.59, 1.79), (0.013, 0.070, 0.145), 1.3),
    "marble": ((2.19, 2.62, 3.00), (0.0021, 0.0041, 0.0071), 1.5),
    "ketchup": ((0.18, 0.07, 0.03), (0.061, 0.97, 1.45), 1.3),
    "wholemilk": ((2.55, 3.21, 3.77), (0.0011, 0.0024, 0.014), 1.3),
    "skimmilk": ((0.70, 1.22, 1.90), (0.0014, 0.0025, 0.0142), 1.3),
    "apple": ((2.29, 2.39, 1.97), (0.0030, 0.0034, 0.046), 1.3),
    "potato": ((0.68, 0.70, 0.55), (0.0024, 0.0090, 0.12), 1.3),
    "chicken1": ((0.15, 0.21, 0.38), (0.015, 0.077, 0.19), 1.3),
    "chicken2": ((0.19, 0.25, 0.32), (0.018, 0.088, 0.20), 1.3),
    "cream": ((7.38, 5.47, 3.15), (0.0002, 0.0028, 0.0163), 1.3),
}


def test_preset_names_are_exactly_the_published_table():
    assert sorted(preset_names()) == sorted(PUBLISHED)
    assert set(JENSEN_PRESETS) == set(PUBLISHED)


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_preset_matches_published_table(name):
    ss, sa, eta = PUBLISHED[name]
    m = preset(name)
    assert m.name == name
    np.testing.assert_allclose(m.sigma_s_prime, ss, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.sigma_a, sa, rtol=0, atol=1e-12)
    assert m.eta == pytest.approx(eta, abs=1e-12)
    assert m.g == 0.0
    # derived quantities from the definitions, not from the module
    st = np.asarray(ss) + np.asarray(sa)
    np.testing.assert_allclose(m.sigma_t, st, rtol=1e-12)
    np.testing.assert_allclose(m.sigma_t_prime, st, rtol=1e-12)
    np.testing.assert_allclose(m.albedo, np.asarray(ss) / st, rtol=1e-12)
    np.testing.assert_allclose(m.sigma_tr, np.sqrt(3 * np.asarray(sa) * st), rtol=1e-12)
    np.testing.assert_allclose(m.mean_free_path, 1 / st, rtol=1e-12)


def test_unknown_preset_names_the_field_and_choices():
    with pytest.raises(KeyError, match=r"material\.preset.*skin1"):
        preset("skin3")


def test_diffuse_albedo_reference_values():
    # R_d of the dipole at α′ = 1 is 1/2·(1 + e^0)·e^0 = 1, at α′ → 0 it vanishes.
    white = Material("w", sigma_a=0.0, sigma_s_prime=1.0, eta=1.0)
    np.testing.assert_allclose(white.diffuse_albedo, 1.0, rtol=1e-12)
    dark = Material("d", sigma_a=1e6, sigma_s_prime=1e-6, eta=1.3)
    assert np.all(dark.diffuse_albedo < 1e-6)
    # monotone in α′ at fixed η
    alb = [Material("x", sigma_a=a, sigma_s_prime=1.0).diffuse_albedo[0] for a in (1.0, 0.1, 0.01)]
    assert alb[0] < alb[1] < alb[2] < 1.0


def _round_trip(m: Material) -> Material:
    d = m.mitsuba_medium()
    return Material.from_mitsuba(m.name, d["sigma_t"]["value"], d["albedo"]["value"], d["scale"],
                                 eta=m.eta, g=m.g)


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_mitsuba_conversion_isotropic(name):
    m = preset(name)
    d = m.mitsuba_medium()
    assert d["type"] == "homogeneous"
    assert d["phase"] == {"type": "isotropic"}
    st = np.asarray(d["sigma_t"]["value"]) * d["scale"]
    ss, sa, _ = PUBLISHED[name]
    # g = 0: σt = σs′ + σa, α = σs′ / σt (world units are mm, no scaling)
    np.testing.assert_allclose(st, np.add(ss, sa), rtol=1e-12)
    np.testing.assert_allclose(d["albedo"]["value"], np.divide(ss, np.add(ss, sa)), rtol=1e-12)
    # Mitsuba's RGB parser needs [0, 1]: the largest channel is exactly 1
    assert max(d["sigma_t"]["value"]) == pytest.approx(1.0, abs=1e-15)
    assert min(d["sigma_t"]["value"]) > 0
    assert d["scale"] == pytest.approx(max(np.add(ss, sa)))
    back = _round_trip(m)
    np.testing.assert_allclose(back.sigma_a, m.sigma_a, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(back.sigma_s_prime, m.sigma_s_prime, rtol=1e-9)


@pytest.mark.parametrize("g", [-0.5, 0.3, 0.9])
def test_mitsuba_conversion_anisotropic_similarity_relation(g):
    base = preset("skin1")
    m = Material("skin1_hg", sigma_a=base.sigma_a, sigma_s_prime=base.sigma_s_prime, eta=1.3, g=g)
    d = m.mitsuba_medium()
    assert d["phase"] == {"type": "hg", "g": g}
    sigma_s = np.asarray(base.sigma_s_prime) / (1 - g)
    st = np.asarray(d["sigma_t"]["value"]) * d["scale"]
    np.testing.assert_allclose(st, sigma_s + np.asarray(base.sigma_a), rtol=1e-12)
    np.testing.assert_allclose(d["albedo"]["value"], sigma_s / (sigma_s + base.sigma_a), rtol=1e-12)
    # the similarity relation: the reduced coefficients are those of the isotropic medium
    np.testing.assert_allclose(m.sigma_s * (1 - g), base.sigma_s_prime, rtol=1e-12)
    np.testing.assert_allclose(m.sigma_t_prime, base.sigma_t, rtol=1e-12)
    np.testing.assert_allclose(m.sigma_tr, base.sigma_tr, rtol=1e-12)
    np.testing.assert_allclose(m.reduced_albedo, base.albedo, rtol=1e-12)
    back = _round_trip(m)
    assert back.g == g
    np.testing.assert_allclose(back.sigma_a, m.sigma_a, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(back.sigma_s_prime, m.sigma_s_prime, rtol=1e-9)


def test_mitsuba_medium_loads_in_mitsuba():
    """The dict is accepted by Mitsuba's parser and gives back σt and α."""
    from difftrans._env import mitsuba

    mi = mitsuba()
    m = Material("hg", sigma_a=(0.032, 0.17, 0.48), sigma_s_prime=(0.74, 0.88, 1.01), g=0.4)
    med = mi.load_dict(m.mitsuba_medium())
    params = mi.traverse(med)
    keys = list(params.keys())
    assert any("sigma_t" in k for k in keys) and any("albedo" in k for k in keys)
    assert params["scale"] == pytest.approx(float(m.sigma_t.max()), rel=1e-6)


def test_scalar_coefficient_broadcasts_and_to_dict_round_trips():
    m = Material("grey", sigma_a=0.01, sigma_s_prime=1.0, eta=1.4, g=0.2)
    assert m.sigma_a == (0.01, 0.01, 0.01)
    d = m.to_dict()
    assert Material(**d) == m


@pytest.mark.parametrize("field,kwargs", [
    ("sigma_a", {"sigma_a": (-0.1, 0.1, 0.1)}),
    ("sigma_s_prime", {"sigma_s_prime": (1.0, -1e-9, 1.0)}),
    ("sigma_a", {"sigma_a": (math.nan, 0.1, 0.1)}),
    ("sigma_s_prime", {"sigma_s_prime": (1.0, math.inf, 1.0)}),
    ("sigma_a", {"sigma_a": (0.1, 0.1)}),
    ("eta", {"eta": 0.99}),
    ("eta", {"eta": math.nan}),
    ("eta", {"eta": "1.3"}),
    ("g", {"g": 1.0}),
    ("g", {"g": -1.0}),
    ("g", {"g": 1.5}),
    ("g", {"g": math.nan}),
])
def test_bad_inputs_name_the_field(field, kwargs):
    args = {"name": "bad", "sigma_a": (0.01, 0.01, 0.01), "sigma_s_prime": (1.0, 1.0, 1.0)} | kwargs
    with pytest.raises(ValueError, match=rf"material\.{field}"):
        Material(**args)


def test_vacuum_is_rejected():
    with pytest.raises(ValueError, match="vacuum"):
        Material("void", sigma_a=0.0, sigma_s_prime=0.0)


def test_pure_absorber_is_allowed_and_has_zero_albedo():
    m = Material("ink", sigma_a=(1.0, 2.0, 3.0), sigma_s_prime=0.0)
    np.testing.assert_array_equal(m.albedo, 0.0)
    d = m.mitsuba_medium()
    assert d["albedo"]["value"] == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(np.asarray(d["sigma_t"]["value"]) * d["scale"], (1, 2, 3))

