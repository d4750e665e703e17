"""Ground-truth settings: the integrator chosen per medium, the sampling settings reported with
every ground truth (and keyed in its cache entries), and checks that refuse or flag media
Mitsuba cannot render correctly.

Conventions: lengths in mm, coefficients in mm⁻¹. "Events" count Mitsuba's path depth: medium
scattering events plus non-null surface interactions (index-matched crossings do not count).
Per-channel quantities are RGB NumPy arrays.

Why Russian roulette needs care here. ``volpathmis`` keeps a path alive after depth ``rr_depth``
with probability q = min(max_c β_c · η², 0.95) and divides its throughput β by q (Mitsuba 3,
``src/integrators/volpathmis.cpp``). In a medium of single-scattering albedo α the throughput
falls by α per scattering event. When α < 0.95, q follows β and a surviving path keeps a weight
≈ 1: RR is then analogue absorption. When α > 0.95 the 0.95 cap binds: a path survives k events
past ``rr_depth`` with probability 0.95ᵏ and then carries the weight (α/0.95)ᵏ, so the second
moment of a deep contribution grows by ``growth`` = α² e^(−1/n_exit)/0.95 per event. With
growth > 1 (marble, milks, cream, apple, skin2: α ≈ 0.99–0.9999) the estimator is heavy-tailed:
the deep paths that carry light to the far side of the object are almost never sampled, and
the image is far too dark at any practical spp. :func:`integrator_for` therefore turns RR off
below the depth the medium's paths need (measurement in its docstring).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..errors import FieldError, InputError
from ..scene import Scene

__all__ = ["INTEGRATOR_TYPE", "PASS_SPP", "PASS_SAMPLES", "PASS_SPP_MIN", "PASS_SPP_MAX",
           "default_pass_spp", "MAX_SAMPLES_PER_RENDER", "RR_MIN_DEPTH", "RR_TAIL",
           "RR_DEPTH_MAX", "RAY_EPSILON", "RAY_OFFSET_WARN", "RAY_OFFSET_REFUSE", "G_WARN", "PIXEL_FRACTION",
           "MediumError", "MediumWarning", "path_stats", "rr_depth_needed", "integrator_for", "truth_settings",
           "key_settings", "check_medium"]

#: Volumetric path tracing with spectral MIS (``volpath`` gives fireflies with chromatic media).
INTEGRATOR_TYPE = "volpathmis"
#: Camera samples one pass should hold at least (:func:`default_pass_spp`). Each ``mi.render``
#: call waits for its longest path and has a fixed cost: measured here on skin_sphere (2 cores),
#: 2048 spp as passes of 32 spp cost +8–25 % at 48² (74k samples per call), +100 % at 16²;
#: 96² at 16 spp (147k samples) +45 %; with ≥ 2¹⁸ samples per call the overhead was within noise.
PASS_SAMPLES = 2**18
#: Bounds of the pass size (samples per pixel).
PASS_SPP_MIN, PASS_SPP_MAX = 16, 256
#: The pass size at 96² (the fit's default resolution), for reference; see default_pass_spp.
PASS_SPP = 32
#: Camera samples per ``mi.render`` call (memory bound); a larger pass is split into parts.
MAX_SAMPLES_PER_RENDER = 2**22
#: Smallest ``rr_depth`` used (Mitsuba's default).
RR_MIN_DEPTH = 5
#: Share ε of the radiance allowed to be carried by paths deeper than the chosen ``rr_depth``.
RR_TAIL = 1e-4
#: Largest ``rr_depth`` used; media needing more are flagged or refused by :func:`check_medium`.
RR_DEPTH_MAX = 100_000
#: Mitsuba 3's relative ray-spawn offset in single precision (``math::RayEpsilon<float>`` =
#: 1500 · 2⁻²⁴): a spawned ray starts (1 + max|p|) · RAY_EPSILON mm from its surface point.
RAY_EPSILON = 1500.0 * 2.0**-24
#: :func:`check_medium` warns when σt · ray offset exceeds this (estimated darkening ≳ 1 %) and
#: refuses beyond RAY_OFFSET_REFUSE (darkening ≳ 20 %). Measured, see :func:`check_medium`.
RAY_OFFSET_WARN = 0.02
RAY_OFFSET_REFUSE = 0.5
#: Henyey–Greenstein anisotropy from which :func:`check_medium` warns about the cost.
G_WARN = 0.9
#: check_medium warns when the medium's longest transport length is below this share of a pixel.
PIXEL_FRACTION = 0.25
#: Share of the radiance lost to the RR_DEPTH_MAX clamp above which a medium is refused.
TAIL_REFUSE = 0.5

_Q_CAP = 0.95  # Mitsuba's cap on the RR survival probability


class MediumError(InputError):
    """A medium the ground-truth renderer cannot render correctly (the message names the field,
    the limit and the fix)."""


class MediumWarning(RuntimeWarning):
    """A medium that renders, but whose ground truth is doubtful (:func:`check_medium`)."""


def _fdr(eta: float) -> float:
    """Diffuse Fresnel reflectance of the inside of a boundary of relative index η (Egan &
    Hilgeman fit, as in :meth:`Material.diffuse_albedo`); ≈ 0 for η = 1."""
    return max(0.0, -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta)


@lru_cache(maxsize=256)
def _stats(radius: float, sigma_t: tuple, sigma_t_prime: tuple, albedo: tuple, g: float,
           eta: float) -> dict:
    st = np.asarray(sigma_t)
    stp = np.maximum(np.asarray(sigma_t_prime), 1e-12)
    alb = np.asarray(albedo)
    fdr = _fdr(eta)
    a_b = (1 + fdr) / (1 - fdr)
    r_eff = radius + 2.0 * a_b / (3.0 * stp)
    n_exit = np.maximum(3.0 * (1.0 - g) * (r_eff * st) ** 2 / math.pi**2, 1.0)
    n_absorb = np.where(alb < 1.0, 1.0 / np.maximum(1.0 - alb, 1e-300), np.inf)
    n_eff = 1.0 / (1.0 / n_exit + 1.0 / n_absorb)
    growth = alb**2 * np.exp(-1.0 / n_exit) / _Q_CAP
    return {"sigma_t": st, "albedo": alb, "n_exit": n_exit, "n_absorb": n_absorb, "n_eff": n_eff,
            "growth": growth, "radius": float(radius), "eta": float(eta)}


def _boundary_eta(scene: Scene) -> float:
    return float(scene.eta) if scene.boundary.type == "rough_dielectric" else 1.0


def _path_stats(scene: Scene) -> dict:
    m = scene.material
    _, radius = scene.mesh.bounding_sphere
    return _stats(float(radius), tuple(map(float, m.sigma_t)), tuple(map(float, m.sigma_t_prime)),
                  tuple(map(float, m.albedo)), float(m.g), _boundary_eta(scene))


def path_stats(scene: Scene) -> dict:
    """Diffusion estimates of how many events the paths in the scene's medium take.

    Per RGB channel, with σt the extinction, α the single-scattering albedo, g the phase
    function's anisotropy and R the mesh's bounding-sphere radius (an upper bound of its size,
    so the estimates err on the deep side):

    * ``n_exit`` = 3 (1 − g) (R_eff σt)² / π²: decay constant, in events, of the probability that
      a walk is still inside a ball of radius R_eff = R + 2A/(3σt′) (diffusion with an
      extrapolated boundary, A = (1 + F_dr)/(1 − F_dr) from the boundary's η; the first
      Dirichlet mode decays as exp(−π² D n / R²) with D = ℓ²/(3(1 − g)) per event, ℓ = 1/σt).
    * ``n_absorb`` = 1/(1 − α): events for the throughput to fall by e (∞ without absorption).
    * ``n_eff`` = 1/(1/n_exit + 1/n_absorb): events for the light still in the medium to fall by
      e; paths deeper than n_eff · ln(1/ε) carry a share ≲ ε of the radiance.
    * ``growth`` = α² e^(−1/n_exit) / 0.95: per-event growth of the second moment of deep
      contributions under Mitsuba's capped RR (> 1: heavy-tailed; reported, not used by the rule).

    Returns:
        dict of RGB arrays (``sigma_t``, ``albedo``, ``n_exit``, ``n_absorb``, ``n_eff``,
        ``growth``) and floats (``radius`` mm, ``eta`` of the boundary).
    """
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in _path_stats(scene).items()}


def rr_depth_needed(scene: Scene) -> float:
    """ln(1/ε) · max_c n_eff: the depth (events) below which the medium's paths carry all but
    ε = :data:`RR_TAIL` of the radiance (before the [RR_MIN_DEPTH, RR_DEPTH_MAX] clamp)."""
    return math.log(1.0 / RR_TAIL) * float(np.max(_path_stats(scene)["n_eff"]))


def integrator_for(scene: Scene) -> dict:
    """The ground-truth integrator for the scene's medium: ``volpathmis``, unlimited depth, and
    no Russian roulette below the depth the medium's paths need.

    Rule: ``rr_depth`` = clamp(⌈ln(1/ε) · max_c n_eff⌉, 5, :data:`RR_DEPTH_MAX`) with ε =
    :data:`RR_TAIL` = 1e-4 and n_eff from :func:`path_stats` (the albedo and the object's size in
    mean free paths). Below that depth no path is rouletted; beyond it the paths carry ≲ 1e-4 of
    the radiance, so the heavy tail of the capped RR (module docstring) no longer matters and
    RR only ends pathological walks. On a 10 mm sphere, index matched: ketchup 16, chicken1 23,
    skin1 105, potato 149, skin2 258, skimmilk 583, apple 1344, marble 1577, wholemilk 2420,
    cream 14 849; marble behind the rough dielectric (η 1.5) 1695. Most paths leave the object
    long before that depth, so high-albedo media cost what no RR at all costs (same image, same
    time, below) and low-albedo media barely more than ``rr_depth`` 5.

    Measured on this machine (2 shared CPU cores, ``llvm_ad_rgb``, Mitsuba 3.9.1; script in the
    ground-truth change's report): preset ``skin_sphere`` (r = 10 mm) with the given material
    (``marble_dielectric``, rough dielectric η 1.5, for "marble/diel"), 48² px, light ``ring2``
    (``sun2``), 90° to the side so the left half is dark; 256 spp as 8 passes of 32 spp;
    reference: 4096 spp without RR (its own s.e. ≤ 0.8 % per region). "zeros": share of the dark
    half's pixels that are exactly 0; "var d" / "var b": mean over the dark / bright half's
    pixels of the variance of the 256-spp pixel (from the spread of the passes) over the
    reference pixel², i.e. squared relative noise; "dark / bright / band": region means (dark
    half, bright half, 2-px silhouette band) over the reference's, ± s.e. from the passes; "s":
    seconds for 256 spp (±30 %: the machine is shared). "none" = no RR (rr_depth 2³⁰).

    ===========  ========  =====  ========  =======  ===========  ===========  ===========  ===
    material     rr_depth  zeros  var d     var b    dark         bright       band         s
    ===========  ========  =====  ========  =======  ===========  ===========  ===========  ===
    ketchup      5         0.00   0.0716    0.0158   1.003±0.009  1.005±0.006  0.990±0.007  0.3
    ketchup      **16**    0.00   0.067     0.0156   1.002±0.008  1.004±0.006  0.990±0.007  0.4
    ketchup      none      0.00   0.0667    0.0156   1.002±0.008  1.004±0.006  0.990±0.007  1.5
    chicken1     5         0.00   0.0286    0.00557  0.998±0.004  0.998±0.004  1.001±0.005  0.6
    chicken1     **23**    0.00   0.0259    0.00533  0.999±0.005  0.999±0.004  1.001±0.005  0.4
    chicken1     none      0.00   0.0259    0.00532  0.999±0.005  0.999±0.004  1.001±0.005  0.5
    skin1        5         0.16   1.85      0.049    1.005±0.019  0.996±0.005  0.996±0.005  0.4
    skin1        **105**   0.01   0.336     0.0285   0.995±0.014  0.998±0.004  0.995±0.005  1.0
    skin1        none      0.00   0.336     0.0285   0.996±0.014  0.998±0.004  0.995±0.005  1.5
    skin2        5         0.43   40.5      3.43     1.056±0.055  1.000±0.008  0.995±0.007  0.6
    skin2        **258**   0.02   0.56      0.0434   1.033±0.020  1.000±0.004  0.992±0.006  1.7
    skin2        none      0.01   0.56      0.0434   1.033±0.020  1.000±0.004  0.992±0.006  1.7
    potato       5         0.01   0.486     0.0365   1.015±0.011  0.998±0.006  0.997±0.008  0.5
    potato       **149**   0.00   0.101     0.0126   1.008±0.012  0.995±0.003  0.992±0.007  0.8
    potato       none      0.00   0.101     0.0126   1.008±0.012  0.995±0.003  0.992±0.007  0.7
    marble       5         0.79   2010      3.1      1.525±1.034  0.975±0.011  0.985±0.019  0.7
    marble       50        0.63   20.5      0.176    0.783±0.117  0.958±0.009  0.975±0.007  1.1
    marble       200       0.32   0.767     0.1      0.806±0.021  0.988±0.006  1.012±0.020  2.7
    marble       **1577**  0.07   0.631     0.0606   1.000±0.016  0.998±0.004  0.993±0.006  3.0
    marble       none      0.07   0.631     0.0606   1.000±0.016  0.998±0.004  0.993±0.006  3.1
    wholemilk    5         0.83   0.553     4.99     0.544±0.055  0.943±0.008  0.978±0.024  1.3
    wholemilk    **2420**  0.09   0.834     0.0738   0.988±0.033  0.997±0.005  0.991±0.008  4.5
    wholemilk    none      0.09   0.834     0.0738   0.988±0.033  0.997±0.005  0.991±0.008  7.5
    marble/diel  5         0.56   0.379     0.505    0.662±0.104  0.907±0.018  0.934±0.030  1.0
    marble/diel  **1695**  0.01   0.977     0.139    0.998±0.029  1.002±0.014  1.016±0.023  6.0
    marble/diel  none      0.01   0.977     0.139    0.998±0.029  1.002±0.014  1.016±0.023  6.9
    ===========  ========  =====  ========  =======  ===========  ===========  ===========  ===

    Reading (**bold**: the rule's depth). With ``rr_depth`` 5, high-albedo media leave most dark
    pixels at exactly 0 and their region means are off by many standard errors: heavy-tailed
    (marble: 1.5 ± 1.0, variance 3000× the rule's) or biased low (wholemilk dark 0.54, bright
    0.94; marble at depths 50–200: dark 0.78–0.81). At the rule's depth the zeros nearly vanish,
    every region mean agrees with the reference within ~2 s.e., and the image equals the one
    without RR bit for bit (no path reached the depth) at the same cost. Low-albedo media
    (ketchup, chicken) are unaffected by the choice; for skin1 the rule's depth costs ~2.5× the
    time of depth 5 but cuts the dark half's per-pixel variance 5.5× (2.2× the efficiency
    there, 0.7× in the bright half), and the dark half is where translucency shows.

    Returns:
        Mitsuba integrator dict ``{"type", "max_depth", "rr_depth"}``.
    """
    need = rr_depth_needed(scene)
    depth = int(min(max(math.ceil(need), RR_MIN_DEPTH), RR_DEPTH_MAX))
    return {"type": INTEGRATOR_TYPE, "max_depth": -1, "rr_depth": depth}


def default_pass_spp(scene: Scene) -> int:
    """Samples per pixel of one pass for the scene's resolution: the smallest power of two
    p ≥ PASS_SPP_MIN with p · W · H ≥ :data:`PASS_SAMPLES`, at most PASS_SPP_MAX (96²: 32,
    64²: 64, 48²: 128, ≤ 32²: 256, ≥ 128²: 16). Renders are sequences of independent passes of
    this size (pass k seeded from (seed, k)), cached so that a longer render extends a shorter
    one; the halves need whole pass pairs, so this is also their granularity."""
    w, h = scene.resolution
    p = PASS_SPP_MIN
    while p < PASS_SPP_MAX and p * w * h < PASS_SAMPLES:
        p *= 2
    return p


def key_settings(scene: Scene, pass_spp: int | None = None) -> dict:
    """The settings that change a rendered pass: part of every ground-truth cache key."""
    from .._env import mitsuba

    mi = mitsuba()
    pass_spp = default_pass_spp(scene) if pass_spp is None else pass_spp
    return {"integrator": integrator_for(scene), "variant": mi.variant(), "mitsuba": mi.__version__,
            "pass_spp": int(pass_spp), "max_samples_per_render": MAX_SAMPLES_PER_RENDER,
            "seeding": "blake2b-32(seed, pass, part)"}


def truth_settings(scene: Scene, pass_spp: int | None = None) -> dict:
    """Everything a report should state about how the scene's ground truth is rendered.

    Returns:
        JSON-ready dict: ``integrator`` (Mitsuba dict), ``variant`` (``cuda_ad_rgb`` where a GPU
        driver is present, else ``llvm_ad_rgb``; see :mod:`difftrans._env`), ``mitsuba``
        (version), ``pass_spp`` (default :func:`default_pass_spp`), ``max_samples_per_render``, ``seeding``, and the RR rule's
        inputs: ``rr_rule`` (text), ``rr_depth_needed``, ``rr_tail`` (ε), ``n_eff`` (RGB
        events), ``albedo`` (RGB), ``radius_mm``.
    """
    st = _path_stats(scene)
    return key_settings(scene, pass_spp) | {
        "rr_rule": "rr_depth = clamp(ceil(ln(1/rr_tail) * max n_eff), 5, 100000): no Russian "
                   "roulette below the depth the medium's paths need",
        "rr_depth_needed": round(rr_depth_needed(scene), 3),
        "rr_tail": RR_TAIL,
        "n_eff": [round(float(x), 3) for x in st["n_eff"]],
        "albedo": [round(float(x), 6) for x in st["albedo"]],
        "radius_mm": round(st["radius"], 4),
    }


def _reach(material) -> float:
    """The longest transport length (mm) over the channels: max(1/σtr, 1/σt′) (diffusion length,
    or the transport mean free path where absorption dominates)."""
    stp = np.maximum(np.asarray(material.sigma_t_prime), 1e-300)
    sigma_tr = np.asarray(material.sigma_tr)
    with np.errstate(divide="ignore"):
        ld = np.where(sigma_tr > 0, 1.0 / np.maximum(sigma_tr, 1e-300), np.inf)
    return float(np.max(np.maximum(ld, 1.0 / stp)))


def _pixel_footprint(scene: Scene) -> float:
    """Width (mm) of one pixel at the distance of the mesh's bounding-sphere centre."""
    cam = scene.camera
    centre, _ = scene.mesh.bounding_sphere
    dist = float(np.linalg.norm(np.asarray(cam.origin, float) - centre))
    return 2.0 * dist * math.tan(math.radians(float(cam.fov)) / 2.0) / float(scene.resolution[0])


def check_medium(scene: Scene, spp: int) -> list[str]:
    """Refuse media Mitsuba cannot render correctly; return warnings for doubtful ones.

    Refused (:class:`MediumError`, a ValueError, with the limit and the fix):

    * **mean free path below Mitsuba's ray offset**: x = max σt · (1 + max|p|) · RAY_EPSILON
      > :data:`RAY_OFFSET_REFUSE` (p: the mesh's vertices, mm). Scattering within the spawn
      offset of the boundary is skipped and the image goes dark. Measured here (skin1 sphere
      r = 10 mm, front light, mean object radiance relative to density 10): the blue channel
      loses 7 % at x = 0.15 (density 100, or density 10 with the sphere moved 100 mm off the
      origin: the error follows x, not the density), 66 % at x = 1.3, and density 10⁴ (x ≈ 15)
      is black. Darkening ≈ 0.5 x for small x, so x > :data:`RAY_OFFSET_WARN` warns.
    * **paths deeper than the RR clamp carry more than half the light**: the medium needs
      ``rr_depth`` > :data:`RR_DEPTH_MAX` and exp(−RR_DEPTH_MAX / n_eff) > 0.5.

    Warned (strings returned, one line each with the reason and the fix):

    * σt · ray offset above :data:`RAY_OFFSET_WARN` (estimated darkening in %).
    * the needed ``rr_depth`` exceeds :data:`RR_DEPTH_MAX`: the clamp loses up to
      exp(−RR_DEPTH_MAX / n_eff) of the light and the rest is heavy-tailed: paths that cannot
      converge at this spp.
    * g ≥ :data:`G_WARN`: every path takes ~1/(1 − g) times the events of the isotropic medium
      with the same σs′ (similarity relation), so at this spp the render is that much slower or
      noisier, for the same diffusion look.
    * the medium's longest transport length max(1/σtr, 1/σt′) is below :data:`PIXEL_FRACTION`
      (¼) of a pixel's footprint at the object: the mean free path is far below a pixel, so the
      object renders as an opaque surface and no subsurface trick can be told from Lambert.

    Args:
        spp: samples per pixel the caller is about to render (named in the messages).

    Returns:
        Warning messages (empty for the presets).
    """
    if isinstance(spp, bool) or not isinstance(spp, int | np.integer) or spp < 1:
        raise FieldError("spp", f"samples per pixel must be a whole number >= 1, got {spp!r}.")
    m = scene.material
    st = _path_stats(scene)
    out: list[str] = []
    # 1. mean free path vs Mitsuba's ray offset
    pmax = float(np.abs(scene.mesh.vertices).max()) if len(scene.mesh.vertices) else 0.0
    offset = (1.0 + pmax) * RAY_EPSILON
    smax = float(np.max(st["sigma_t"]))
    x = smax * offset
    limit = RAY_OFFSET_REFUSE / offset
    if x > RAY_OFFSET_REFUSE:
        raise MediumError(
            f"material: extinction σt = {smax:.4g} mm⁻¹ (mean free path {1 / smax:.3g} mm) is too "
            f"dense for Mitsuba: its ray offset at this scene's coordinates is {offset:.2g} mm = "
            f"{x:.2g} mean free paths (limit {RAY_OFFSET_REFUSE}), so scattering near the surface "
            f"is skipped and the ground truth would be far too dark or black. Lower "
            f"material.density or the coefficients so that σt <= {limit:.4g} mm⁻¹ (the look of "
            f"an optically thick medium hardly changes beyond that), or move the object nearer "
            f"the origin.")
    if x > RAY_OFFSET_WARN:
        out.append(
            f"material: Mitsuba's ray offset ({offset:.2g} mm at this scene's coordinates) spans "
            f"{x:.2g} mean free paths of the medium (σt = {smax:.4g} mm⁻¹ = σs′/(1 − g) + σa): the "
            f"ground truth is about {50 * x:.0f} % too dark. Keep σt <= {RAY_OFFSET_WARN / offset:.4g} "
            "mm⁻¹ for < 1 % (lower material.density, or material.g).")
    # 2. RR clamp
    need = rr_depth_needed(scene)
    if need > RR_DEPTH_MAX:
        n_eff = float(np.max(st["n_eff"]))
        tail = math.exp(-RR_DEPTH_MAX / n_eff)
        msg = (f"material: paths in this medium need ~{need:.3g} scattering events (albedo "
               f"{float(np.max(st['albedo'])):.6f}, object {2 * st['radius']:.3g} mm = "
               f"{2 * st['radius'] * smax:.3g} mean free paths across, g = {m.g}), beyond the "
               f"Russian-roulette limit of {RR_DEPTH_MAX} events")
        if tail > TAIL_REFUSE:
            raise MediumError(
                msg + f": about {100 * tail:.0f} % of the light would be lost. Lower material.g "
                "(the similarity relation keeps the look with g = 0), add absorption, or use a "
                "smaller object.")
        out.append(msg + f": up to {100 * tail:.2g} % of the light is lost and deep paths are "
                   f"heavy-tailed, which more spp cannot converge ({spp} spp asked). Lower "
                   "material.g or the density.")
    # 3. anisotropy cost
    if m.g >= G_WARN:
        out.append(
            f"material.g = {m.g}: each path takes ~{1 / (1 - m.g):.0f}x the scattering events of "
            f"the isotropic medium with the same sigma_s_prime, so {spp} spp costs that much more "
            "time (or gives that much more noise) for the same diffusion look. Use g = 0 (the "
            "similarity relation) unless the single-scattering lobe matters.")
    # 4. translucency below a pixel
    reach = _reach(m)
    fp = _pixel_footprint(scene)
    if PIXEL_FRACTION * fp > reach:
        out.append(
            f"material: light travels at most {reach:.3g} mm in the medium (1/σtr or 1/σt′ of its "
            f"longest channel; mean free path {1 / smax:.3g} mm), far less than a pixel "
            f"({fp:.3g} mm at the object): the object renders as an opaque surface at this "
            "resolution and no subsurface trick can be told from Lambert. Lower "
            "material.density or raise the resolution.")
    return out
