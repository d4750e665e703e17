"""The fitted parameters in engine terms (``engine.json``): every constant with its unit and
meaning, the exported blur kernel, and — where meaningful — subsurface-profile and fog settings
of the engines' own implementations, each marked exact or approximate, plus an explicit list of
what does not map.

Mappings:

* Burley profiles (TSD ``burley``, pre-integrated ``burley``): Burley's shape parameter d per
  channel is Unity HDRP's Diffusion Profile *scattering distance* (its Burley shape s = 1/d;
  profile distances in mm at World Scale 1) — exact; Unreal's Subsurface Profile (Burley, "Enable
  Mean Free Path") takes the mean free path ℓ = d·s(A) with the searchlight scaling
  s(A) = 1.85 − A + 7|A − 0.8|³ of the surface albedo A (Christensen & Burley 2015) — exact up to
  the engine using the same scaling; ℓ is given in mm and cm (Unreal units).
* Gaussian kernels (TSD ``gauss``/``gaussians``, pre-integrated ``gaussians``): the Burley d with
  the same mean squared radius (a 2D Gaussian of variance v has E[r²] = 2v, Burley 14 d²), so
  d_c = √(Σ_j w_jc v_j / 7) — approximate (the shapes differ).
* TSD's sharp mix m: Unreal's per-channel *Tint* (share of the blurred image) = 1 − m.
* depth-map transmission: the fitted T(t) as an exponential (exact for ``exp``; a log-linear fit
  for ``ramp``, with its error) and its normalised colour at a few thicknesses (a transmission
  tint); engines derive transmission from the profile and a thickness map, so this is guidance.
* physical fog: extinction σ (per mm and per m), mean free path 1/σ, single-scattering albedo
  4π·β (β = albedo/4π for an isotropic phase function) — exact per channel; engines with a scalar
  fog distance lose the colour of σ (a luminance-weighted value is given).

Conventions: lengths mm unless a key says otherwise; colours linear RGB.
"""

from __future__ import annotations

import numpy as np

from .blur import blur_kernel
from .params import LoadedParams

__all__ = ["ENGINE_FORMAT", "ENGINE_VERSION", "engine_mapping", "searchlight_scale",
           "burley_d_from_variance", "CONSTANT_INFO"]

ENGINE_FORMAT = "difftrans-engine"
ENGINE_VERSION = 1
_LUMA = np.array([0.2126, 0.7152, 0.0722])

#: field name -> (unit, meaning) for the constants section
CONSTANT_INFO = {
    "albedo": ("unitless", "diffuse albedo, linear RGB"),
    "wrap": ("unitless", "per-channel wrap w (0 = Lambert, 1 = wraps the whole sphere)"),
    "ramp": ("unitless", "lookup table texels (see textures.json for the axis)"),
    "amplitude": ("unitless", "transmittance at zero thickness T(0)"),
    "sigma": ("1/mm", "extinction coefficient"),
    "d": ("mm", "Burley shape parameter d"),
    "inscatter": ("1/sr", "in-scattered radiance per unit irradiance"),
    "extinction": ("unitless", "fog extinction ramp F_ex(t)"),
    "variances": ("mm^2", "Gaussian variances"),
    "weights": ("unitless", "per-channel mixture weights (columns sum to 1)"),
    "mix": ("unitless", "share of the sharp irradiance mixed back in"),
    "table": ("unitless", "pre-integrated table D(n.l, kappa) with albedo folded in"),
}


def searchlight_scale(albedo) -> np.ndarray:
    """Christensen–Burley searchlight scaling s(A) = 1.85 − A + 7|A − 0.8|³ (d = ℓ / s)."""
    a = np.clip(np.asarray(albedo, np.float64), 0.0, 1.0)
    return 1.85 - a + 7.0 * np.abs(a - 0.8) ** 3


def burley_d_from_variance(v) -> np.ndarray:
    """The Burley d with the same mean squared radius as a 2D Gaussian mixture of variance v."""
    return np.sqrt(np.maximum(np.asarray(v, np.float64), 0.0) / 7.0)


def _l(x) -> list:
    return np.round(np.asarray(x, np.float64), 9).tolist()


def _profile(d, albedo, exact: bool, derived: str, mix=None) -> dict:
    d = np.asarray(d, np.float64)
    out = {"burley_d_mm": _l(d), "exact": exact, "derived_from": derived}
    hd = {"scattering_distance_mm": _l(d), "scattering_color": _l(d / max(d.max(), 1e-30)),
          "multiplier_mm": float(d.max()),
          "note": "HDRP Diffusion Profile (Burley): shape parameter s = 1/d; distances in mm at World Scale 1"}
    out["unity_hdrp"] = hd
    if albedo is not None:
        a = np.asarray(albedo, np.float64)
        mfp = d * searchlight_scale(a)
        ue = {"surface_albedo": _l(a), "enable_mean_free_path": True,
              "mean_free_path_mm": _l(mfp), "mean_free_path_color": _l(mfp / max(mfp.max(), 1e-30)),
              "mean_free_path_distance_cm": float(mfp.max() / 10.0),
              "note": "Unreal Subsurface Profile (Burley): mean free path = d * s(A), "
                      "s(A) = 1.85 - A + 7|A - 0.8|^3; distances in cm assume 1 unit = 1 cm "
                      "(adjust World Unit Scale otherwise)"}
        if mix is not None and np.size(mix):
            ue["tint"] = _l(1.0 - np.asarray(mix, np.float64))
            ue["tint_note"] = "Tint = share of the blurred image = 1 - the fitted sharp mix (non-physical in UE too)"
        out["unreal"] = ue
    return out


def _kernel_profile(kind: str, p, with_mix: bool) -> dict:
    mix = getattr(p, "mix", None) if with_mix else None
    if kind == "burley":
        return _profile(p.d, p.albedo, True, "fitted Burley d", mix)
    if kind == "gauss":
        v = np.asarray(p.sigma, np.float64) ** 2
        return _profile(burley_d_from_variance(v), p.albedo, False,
                        "moment-matched to the fitted per-channel Gaussian (E[r^2] = 2 sigma^2 = 14 d^2)", mix)
    v = np.asarray(p.variances, np.float64)[:, None] * np.asarray(p.weights, np.float64)
    return _profile(burley_d_from_variance(v.sum(0)), p.albedo, False,
                    "moment-matched to the fitted sum of Gaussians (sum_j w_jc v_j = 7 d_c^2)", mix)


def _transmission(t, p) -> tuple[dict, list[str]]:
    o = t.options
    prof = o["profile"]
    t_max = float(o["t_max"])
    ts = np.array([0.0, 0.25, 0.5]) * t_max
    import jax.numpy as jnp

    from difftrans.render.depthmap import transmission_profile

    vals = np.asarray(transmission_profile(p, jnp.asarray(ts, jnp.float32), prof, t_max), np.float64)
    tint = {f"{x:g}mm": _l(v / max(v.max(), 1e-30)) for x, v in zip(ts, vals, strict=True)}
    out = {"profile": prof, "bias_mm": float(o["bias"]), "t_max_mm": t_max, "fresnel": bool(o["fresnel"]),
           "transmission_tint": tint,
           "tint_note": "normalised colour of T(t) at these thicknesses (e.g. Unreal's Transmission Tint Color)"}
    missing = []
    if prof == "exp":
        out.update({"exponential": {"amplitude": _l(p.amplitude), "extinction_per_mm": _l(p.sigma),
                                    "exact": True}})
    elif prof == "burley":
        out.update({"burley": {"amplitude": _l(p.amplitude), "d_mm": _l(p.d), "exact": True,
                               "note": "the Burley profile along the thickness: HDRP thick-object "
                                       "transmission evaluates its profile the same way"}})
    else:
        ramp = np.asarray(p.ramp, np.float64)
        x = np.linspace(0.0, t_max, ramp.shape[0])
        sig, amp, rms = [], [], []
        for c in range(3):
            ok = ramp[:, c] > 1e-6
            if ok.sum() >= 2:
                k, b0 = np.polyfit(x[ok], np.log(ramp[ok, c]), 1)
                sig.append(float(-k))
                amp.append(float(np.exp(b0)))
                rms.append(float(np.sqrt(np.mean((np.log(ramp[ok, c]) - (k * x[ok] + b0)) ** 2))))
            else:
                sig.append(float("nan"))
                amp.append(float(ramp[0, c]))
                rms.append(float("nan"))
        out["exponential"] = {"amplitude": _l(amp), "extinction_per_mm": [round(s, 9) for s in sig],
                              "log_rms_error": rms, "exact": False,
                              "note": "log-linear fit to the ramp texels (texels below 1e-6 ignored)"}
        missing.append("transmission: the fitted ramp is a free-form T(t); engines take an exponential / "
                       "profile-derived transmission, so the ramp maps only through its exponential fit "
                       "(or bind the exported ramp texture with the exported shader)")
    if o["thickness"] != "map":
        missing.append(f"transmission: fitted with ray-cast thickness ({o['thickness']}); a game's depth "
                       "map adds its own sampling error")
    missing.append("transmission: engines derive transmission from the diffusion profile and a "
                   "(baked or shadow-map) thickness; they have no free per-channel T(t), so the tint "
                   "and extinction above are guidance, not an exact setting")
    return out, missing


def engine_mapping(lp: LoadedParams) -> dict:
    """The ``engine.json`` document."""
    consts = {}
    for key, v in lp.flat.items():
        unit, meaning = CONSTANT_INFO.get(key.split(".", 1)[1], ("", ""))
        if key.endswith(".sigma") and key.startswith("tsd"):
            unit, meaning = "mm", "Gaussian standard deviation per channel"
        consts[key] = {"value": v.tolist(), "shape": list(v.shape), "unit": unit, "meaning": meaning}
    eng: dict = {}
    missing: list[str] = []
    for t in lp.model.terms:
        p = lp.params[t.name]
        o = t.options
        if t.name == "lambert":
            eng["lambert"] = {"base_color_linear": _l(p.albedo), "exact": True}
        elif t.name == "wrap":
            if o["variant"] == "baked":
                missing.append("wrap (baked): a free-form n.l ramp; no engine parameter takes it "
                               "(use the exported shader and wrap_ramp texture)")
            else:
                eng["wrap"] = {"base_color_linear": _l(p.albedo), "wrap": _l(p.wrap), "variant": o["variant"]}
                missing.append("wrap: engines have no per-channel wrap-lighting parameter (it is not a "
                               "diffusion profile); use the exported shader")
        elif t.name == "transmission":
            eng["transmission"], miss = _transmission(t, p)
            missing += miss
        elif t.name == "fog":
            if o["form"] == "physical":
                s = np.asarray(p.sigma, np.float64)
                alb = 4.0 * np.pi * np.asarray(p.inscatter, np.float64)
                eng["fog"] = {"extinction_per_mm": _l(s), "extinction_per_m": _l(s * 1000.0),
                              "mean_free_path_mm": _l(1.0 / np.maximum(s, 1e-30)),
                              "mean_free_path_luminance_mm": float(1.0 / max(float(_LUMA @ s), 1e-30)),
                              "single_scattering_albedo": _l(alb), "exact": True,
                              "note": "homogeneous medium, isotropic phase: e.g. HDRP Local Volumetric Fog "
                                      "(Fog Distance = mean free path in m, Single Scattering Albedo) or "
                                      "Unreal Volumetric Fog (Albedo, Extinction Scale)"}
                if np.any(alb > 1.0):
                    missing.append("fog: 4*pi*beta exceeds 1 in some channel (the fit folds multiple "
                                   "scattering into beta); clamp the engine's albedo to 1")
                missing.append("fog: engines with a scalar fog distance lose the colour of sigma "
                               "(use mean_free_path_luminance_mm)")
            else:
                missing.append(f"fog ({o['form']}): free-form thickness ramps; no engine fog parameter "
                               "takes them (use the exported shader and fog ramp textures)")
        elif t.name == "tsd":
            k = blur_kernel(o, p)
            eng["tsd_blur"] = {"kernel": k.kind, "components": k.components,
                               "sigma_mm": _l(k.sigma_mm), "weight": _l(k.weight), "edge": k.edge,
                               "exact": k.exact, "note": k.note,
                               "texels_per_mm": "a uniform: the light map's texel density"}
            eng["subsurface_profile"] = _kernel_profile(o["kernel"], p, o["mix"])
            if o["stretch"]:
                missing.append("tsd: the fit's UV-stretch correction (blur at several densities blended "
                               "per texel) is not exported; the blur uses one texel density")
            if o["mix"]:
                missing.append("tsd: the sharp mix has no HDRP equivalent (Unreal: Tint = 1 - mix)")
        elif t.name == "preintegrated":
            eng["preintegrated"] = {"lut": o["lut"], "kappa_max_per_mm": float(o["kappa_max"]),
                                    "table": "preintegrated_table (textures.json)"}
            if o["lut"] == "profile":
                eng["subsurface_profile"] = _kernel_profile(o["kernel"], p, False)
            else:
                missing.append("preintegrated (grid): the table was fitted directly, not from a profile; "
                               "only the table maps (no diffusion-profile parameters)")
            missing.append("preintegrated: engines' built-in pre-integrated skin (e.g. Unreal's "
                           "Preintegrated Skin model) uses its own fixed LUT; bind the exported table "
                           "with the exported shader instead")
    if lp.specular:
        eng["specular"] = {"model": "GGX", "roughness_alpha": lp.roughness, "eta": lp.eta,
                           "note": "the scene's known boundary, not fitted"}
    return {"format": ENGINE_FORMAT, "version": ENGINE_VERSION, "model": lp.name,
            "options": lp.doc.get("options", {}), "terms": lp.doc.get("terms", {}),
            "source": {"scene": lp.doc.get("scene"), "scene_hash": lp.doc.get("scene_hash"),
                       "versions": lp.doc.get("versions", {}), "params": lp.path},
            "units": {"length": "mm", "colour": "linear RGB"}, "eta": lp.eta,
            "constants": consts, "engine": eng, "does_not_map": missing}
