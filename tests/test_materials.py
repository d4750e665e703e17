"""Materials: the Jensen et al. 2001 table, derived quantities, the Mitsuba conversion and input
validation.

The table is spot-checked against a few entries typed here independently (from pbrt-v3's
``SubsurfaceParameterTable``, src/core/medium.cpp, which cites Jensen et al. 2001; Mitsuba 0.6's
src/medium/materials.h agrees but for chicken red σa, see below), not against a copy of the
module's table. Derived quantities are checked against *other* formulas for the same physics
(σtr from the diffusion coefficient, the dipole's total reflectance by numerically integrating its
radial profile, F_dr by integrating Fresnel's equations), never against the module's expressions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from difftrans.errors import FieldError
from difftrans.materials import JENSEN_PRESETS, Material, preset, preset_names

# A handful of entries, typed from pbrt-v3 src/core/medium.cpp (mm⁻¹): σs′ RGB, σa RGB; η from
# Mitsuba 0.6 materials.h (marble 1.5, the others 1.3).
SPOT = {
    "skin1": ((0.74, 0.88, 1.01), (0.032, 0.17, 0.48), 1.3),
    "marble": ((2.19, 2.62, 3.00), (0.0021, 0.0041, 0.0071), 1.5),
    "ketchup": ((0.18, 0.07, 0.03), (0.061, 0.97, 1.45), 1.3),
    "cream": ((7.38, 5.47, 3.15), (0.0002, 0.0028, 0.0163), 1.3),
    # pbrt lists chicken red σa as 0.015 (Mitsuba 0.6: 0.0015); the module follows pbrt
    "chicken1": ((0.15, 0.21, 0.38), (0.015, 0.077, 0.19), 1.3),
}
# the eleven materials of Jensen et al. 2001's table (names only)
JENSEN_NAMES = {"apple", "chicken1", "chicken2", "cream", "ketchup", "marble", "potato",
                "skimmilk", "skin1", "skin2", "wholemilk"}


def test_preset_names_are_the_jensen_materials():
    assert set(preset_names()) == JENSEN_NAMES
    assert set(JENSEN_PRESETS) == JENSEN_NAMES


@pytest.mark.parametrize("name", sorted(SPOT))
def test_preset_matches_independently_typed_entry(name):
    ss, sa, eta = SPOT[name]
    m = preset(name)
    assert m.name == name
    np.testing.assert_allclose(m.sigma_s_prime, ss, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.sigma_a, sa, rtol=0, atol=1e-12)
    assert m.eta == pytest.approx(eta, abs=1e-12)
    assert m.g == 0.0


def test_every_preset_is_physically_plausible():
    """What the table must satisfy whatever its digits: positive coefficients, scattering above
    absorption in red (σs′ > σa for all eleven), η between water-like 1.3 and glass-like 1.5."""
    for name in preset_names():
        m = preset(name)
        assert min(m.sigma_s_prime) > 0 and min(m.sigma_a) > 0, name
        assert m.sigma_s_prime[0] > m.sigma_a[0], name
        assert 1.3 <= m.eta <= 1.5, name


def test_derived_quantities_hand_worked_skin1_red_and_marble_blue():
    # skin1 red: σt′ = 0.74 + 0.032 = 0.772; D = 1/(3·0.772) = 0.43178 mm;
    # σtr = √(0.032 / 0.43178) = 0.27224 mm⁻¹; diffuse mean free path ℓd = 1/σtr = 3.6733 mm
    s = preset("skin1")
    assert s.sigma_t_prime[0] == pytest.approx(0.772, rel=1e-12)
    assert s.sigma_tr[0] == pytest.approx(0.27224, rel=1e-4)
    assert 1.0 / s.sigma_tr[0] == pytest.approx(3.6733, rel=1e-4)
    assert s.mean_free_path[0] == pytest.approx(1 / 0.772, rel=1e-12)
    assert s.reduced_albedo[0] == pytest.approx(0.74 / 0.772, rel=1e-12)
    # marble blue: σt′ = 3.0071, σtr = √(0.0071 · 3 · 3.0071) = 0.25308 mm⁻¹ (ℓd ≈ 3.95 mm)
    m = preset("marble")
    assert m.sigma_tr[2] == pytest.approx(0.25308, rel=1e-4)


@pytest.mark.parametrize("name", sorted(JENSEN_NAMES))
def test_sigma_tr_from_the_diffusion_coefficient(name):
    """σtr = √(σa / D) with the diffusion coefficient D = 1 / (3 σt′) (Jensen et al. 2001, eq. 4
    and after): a second route to the module's √(3 σa σt′)."""
    m = preset(name)
    sa = np.asarray(m.sigma_a)
    sigma_t_prime = np.asarray(m.sigma_s_prime) + sa
    diffusion = 1.0 / (3.0 * sigma_t_prime)
    np.testing.assert_allclose(m.sigma_tr, np.sqrt(sa / diffusion), rtol=1e-12)
    # the fluence of a point source, exp(−σtr r)/r, solves D ∇²φ = σa φ: check by finite differences
    r = np.linspace(2.0, 6.0, 4001)
    for c in range(3):
        u = np.exp(-m.sigma_tr[c] * r)  # r·φ; ∇²φ = (r φ)'' / r for a radial φ
        lap = np.gradient(np.gradient(u, r), r)[50:-50] / r[50:-50]
        phi = (u / r)[50:-50]
        np.testing.assert_allclose(diffusion[c] * lap, sa[c] * phi, rtol=2e-3)


def _fresnel_unpolarised(n1: float, n2: float, cos_i: float) -> float:
    sin_t = n1 / n2 * math.sqrt(max(0.0, 1.0 - cos_i * cos_i))
    if sin_t >= 1.0:
        return 1.0  # total internal reflection
    cos_t = math.sqrt(1.0 - sin_t * sin_t)
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)
    return 0.5 * (rs * rs + rp * rp)


def _fdr_numeric(eta: float) -> float:
    """Diffuse Fresnel reflectance seen from inside: ∫ 2μ F(μ) dμ over the hemisphere."""
    crit = math.sqrt(1.0 - 1.0 / eta**2)
    return quad(lambda mu: 2 * mu * _fresnel_unpolarised(eta, 1.0, mu), 0.0, 1.0, points=[crit],
                limit=200)[0]


def _fdr_jensen(eta: float) -> float:
    # Jensen et al. 2001, after eq. 5 (Egan & Hilgeman's fit)
    return -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta


def _dipole_total_reflectance(sigma_a: float, sigma_s_prime: float, fdr: float) -> float:
    """∫₀^∞ 2πr R_d(r) dr of Jensen et al. 2001's dipole profile (eq. 5), numerically."""
    st = sigma_a + sigma_s_prime
    alpha = sigma_s_prime / st
    tr = math.sqrt(3.0 * sigma_a * st)
    a_coef = (1.0 + fdr) / (1.0 - fdr)
    zr = 1.0 / st
    zv = zr * (1.0 + 4.0 / 3.0 * a_coef)

    def profile(r):
        dr, dv = math.hypot(r, zr), math.hypot(r, zv)
        return alpha / (4 * math.pi) * (zr * (tr * dr + 1) * math.exp(-tr * dr) / dr**3
                                         + zv * (tr * dv + 1) * math.exp(-tr * dv) / dv**3)

    # the profile falls like exp(−σtr r)/r²: integrate to 60 transport lengths, in pieces
    edges = [0.0, zr, 10 * zr, 1.0 / tr, 10.0 / tr, 60.0 / tr]
    edges = sorted(set(edges))
    return sum(quad(lambda r: 2 * math.pi * r * profile(r), a, b, limit=200)[0]
               for a, b in zip(edges[:-1], edges[1:], strict=True))


def test_fdr_fit_matches_the_fresnel_integral():
    """The polynomial the dipole uses approximates the hemispherical Fresnel reflectance from
    inside to ~1e-3 over the η of the table (and stays within 0.02 up to η = 3)."""
    for eta in (1.1, 1.3, 1.5, 2.0):
        assert _fdr_jensen(eta) == pytest.approx(_fdr_numeric(eta), abs=2e-3)
    assert _fdr_jensen(3.0) == pytest.approx(_fdr_numeric(3.0), abs=2e-2)
    # a known figure: about 44 % of diffuse light inside skin (η = 1.3) is reflected back in
    assert _fdr_numeric(1.3) == pytest.approx(0.4445, abs=5e-4)


@pytest.mark.parametrize("name", sorted(JENSEN_NAMES))
def test_diffuse_albedo_is_the_integral_of_the_dipole_profile(name):
    m = preset(name)
    got = m.diffuse_albedo
    for c in range(3):
        # the closed form of the module against the numerical integral of the same dipole
        want = _dipole_total_reflectance(m.sigma_a[c], m.sigma_s_prime[c], _fdr_jensen(m.eta))
        assert got[c] == pytest.approx(want, rel=1e-6, abs=1e-9), (name, c)
        # and with F_dr from Fresnel's equations instead of the fit
        exact = _dipole_total_reflectance(m.sigma_a[c], m.sigma_s_prime[c], _fdr_numeric(m.eta))
        assert got[c] == pytest.approx(exact, rel=5e-3, abs=1e-6), (name, c)


def test_unknown_preset_names_the_field_and_choices():
    with pytest.raises(FieldError, match=r"^material\.preset: .*skin1") as exc:
        preset("skin3")
    assert exc.value.field == "material.preset"


def test_diffuse_albedo_limits_and_monotonicity():
    # R_d of the dipole at α′ = 1 is 1/2·(1 + e^0)·e^0 = 1, at α′ → 0 it vanishes.
    white = Material("w", sigma_a=0.0, sigma_s_prime=1.0, eta=1.0)
    np.testing.assert_allclose(white.diffuse_albedo, 1.0, rtol=1e-12)
    dark = Material("d", sigma_a=1e6, sigma_s_prime=1e-6, eta=1.3)
    assert np.all(dark.diffuse_albedo < 1e-6)
    # monotone in α′ at fixed η
    alb = [Material("x", sigma_a=a, sigma_s_prime=1.0).diffuse_albedo[0] for a in (1.0, 0.1, 0.01)]
    assert alb[0] < alb[1] < alb[2] < 1.0
    # a mismatched boundary traps light inside and lowers R_d
    lo = Material("x", sigma_a=0.01, sigma_s_prime=1.0, eta=1.5).diffuse_albedo[0]
    hi = Material("x", sigma_a=0.01, sigma_s_prime=1.0, eta=1.1).diffuse_albedo[0]
    assert lo < hi


def _round_trip(m: Material) -> Material:
    d = m.mitsuba_medium()
    return Material.from_mitsuba(m.name, d["sigma_t"]["value"], d["albedo"]["value"], d["scale"],
                                 eta=m.eta, g=m.g)


@pytest.mark.parametrize("name", sorted(JENSEN_NAMES))
def test_mitsuba_conversion_isotropic(name):
    m = preset(name)
    d = m.mitsuba_medium()
    assert d["type"] == "homogeneous"
    assert d["phase"] == {"type": "isotropic"}
    st = np.asarray(d["sigma_t"]["value"]) * d["scale"]
    ss, sa = m.sigma_s_prime, m.sigma_a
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
    ("sigma_a", {"sigma_a": "0.1"}),
    ("sigma_a", {"sigma_a": (True, 0.1, 0.1)}),
    ("sigma_s_prime", {"sigma_s_prime": [1.0, "1", 1.0]}),
    ("eta", {"eta": True}),
    ("g", {"g": False}),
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

