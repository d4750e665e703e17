"""Generate a self-contained GLSL 330 / HLSL shading function per fitted model.

The file defines ``$f3 dt_shade(DtSurface s, DtLight light)``: the outgoing radiance of one
surface sample lit by one light (W·mm⁻²·sr⁻¹, linear RGB), the same number the JAX model computes
per sub-sample — so the function runs once per light and the caller sums lights. Fitted constants
are inlined as ``DT_<TERM>_<FIELD>`` with their physical meaning and unit; the only run-time
inputs are the surface sample, the light, the light-space depth maps (``dt_depth_*`` for the
translucency thickness, ``dt_shadow_*`` for shadowing) and the lookup tables (``dt_<table>``).

Inputs and conventions (lengths in mm everywhere):

* ``DtSurface``: world position, unit shading normal, unit view vector (towards the camera),
  atlas uv, mean curvature (mm⁻¹; pre-integrated), view-ray thickness through the volume (mm;
  fog, 0 where no fog) and the radiance behind it (fog). The caller runs ``dt_shade`` only where
  the object covers the pixel (fog: where the fog volume does; elsewhere it shows the backdrop).
* ``DtLight``: kind 0 point / 1 spot / 2 directional, position (mm), unit direction of travel,
  intensity (W/sr, or W/mm² irradiance for directional), spot cut-off and beam half-angles in
  radians (Mitsuba's linear-in-angle fall-off). E = I/d² (point, spot).
* light-space maps: an R32F texture holding the **distance** from the light (radial for
  point/spot, along ``axis`` from the near plane for directional, ``far`` where it saw nothing),
  with the matrix ``view_proj`` (world → clip, column vectors) it was rendered with; stored as the
  API renders it (GL: row 0 at ndc y = −1; D3D: row 0 at ndc y = +1). Lookups are manual bilinear
  (four ``texelFetch``) with ``far`` outside the map, so any sampler state works; shadows are 2×2
  percentage-closer filtered after a 1.5-texel normal offset, as :mod:`difftrans.render.shadowmap`.
* tables: bilinear, clamp to edge, coordinates from :func:`difftrans.render.ramps.texture_coord`;
  the PNG16 files store value/scale (``DT_<TABLE>_SCALE`` multiplies them back), the EXR files the
  values — ``#define DT_LUT_FLOAT 1`` before this code when binding the EXRs.
* texture-space diffusion: ``dt_shade`` reads this light's blurred irradiance map
  ``dt_tsd_light_map`` (float RGB, clamp to edge) at ``s.uv``; the file also holds the three passes
  that make it (:mod:`difftrans.export.blur`): ``dt_tsd_texel`` (irradiance of one atlas texel),
  ``dt_tsd_blur_h`` (one component, along u) and ``dt_tsd_blur_v`` (along v, combining the
  components read from ``dt_tsd_num<j>`` / ``dt_tsd_den<j>``).

Rough-dielectric scenes add the known GGX reflection lobe (η and α of the scene, not fitted).
The shared code blocks live in :mod:`difftrans.export.shader_library`; this module writes the
per-term functions with the fitted constants and assembles the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .blur import MAX_RADIUS, RADIUS_SIGMAS, blur_kernel
from .codegen import Dialect
from .luts import Lut, model_luts
from .params import LoadedParams
from .shader_library import (
    ENTRY_NORMAL,
    FRESNEL,
    MAP,
    SPECULAR,
    STRUCTS,
    THICKNESS,
    TSD_TEXEL_AND_H,
    TSD_V,
    TSD_V_COMPONENT,
    VISIBILITY,
)

__all__ = ["ShaderSource", "shader_source", "shader_interface"]


@dataclass
class ShaderSource:
    """A generated shader file and its interface (uniforms and textures it expects)."""

    dialect: str
    code: str
    textures: dict = field(default_factory=dict)  # sampler name -> what to bind
    uniforms: dict = field(default_factory=dict)  # uniform name -> meaning
    entry_points: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def _upper(*parts) -> str:
    return "DT_" + "_".join(p.upper() for p in parts)


class _Builder:
    """Collects the pieces of one file."""

    def __init__(self, lp: LoadedParams, d: Dialect):
        self.lp, self.d = lp, d
        self.consts: list[str] = []
        self.textures: list[str] = []
        self.code: list[str] = []
        self.calls: list[str] = []
        self.needs: set[str] = set()
        self.tex_doc: dict = {}
        self.uni_doc: dict = {}
        self.notes: list[str] = []
        self.luts = {lut.param: lut for lut in model_luts(lp)}

    def r(self, template: str, **kw) -> str:
        return self.d.render(template, **kw)

    def const(self, kind, name, value, comment):
        self.consts.append(self.d.const(kind, name, value, comment))

    def vec(self, term: str, fld: str, comment: str, name: str | None = None):
        v = np.asarray(getattr(self.lp.params[term], fld), np.float64).reshape(-1)
        self.const("f3", name or _upper(term, fld), v, comment)

    def table(self, lut: Lut):
        tname = _upper(lut.name)
        self.textures.append(self.d.texture(lut.name, f"{lut.value}; {lut.width}x{lut.height} texels, "
                                            f"file {lut.name}.linear16.png / .linear.exr"))
        self.consts.append(f"#if DT_LUT_FLOAT\n{self.d.const('float', tname + '_SCALE', 1.0, 'EXR: values as stored')}\n"
                           f"#else\n{self.d.const('float', tname + '_SCALE', lut.scale, 'PNG16: value = texel * scale')}\n#endif")
        self.const("float", tname + "_TEXELS_U", lut.width, f"texels along u ({lut.u.quantity})")
        if lut.v is not None:
            self.const("float", tname + "_TEXELS_V", lut.height, f"texels along v ({lut.v.quantity})")
        self.tex_doc[f"dt_{lut.name}"] = {"table": lut.name, "files": [f"{lut.name}.linear16.png",
                                                                        f"{lut.name}.linear.exr"],
                                          "filter": "bilinear", "address": "clamp to edge"}
        return tname

    def light_map(self, m: str, what: str, normal: bool, uniforms: list, textures: list, code: list):
        """Declare light-space map ``m`` (uniforms, textures, lookup helpers) into the given lists."""
        d = self.d
        textures.append(d.texture(f"{m}_map", f"{what} map: R32F distance from the light, mm "
                                               "(far where nothing was hit)"))
        self.tex_doc[f"dt_{m}_map"] = {"what": f"{what} map (R32F distance, mm)", "filter": "any (texelFetch)"}
        if normal:
            textures.append(d.texture(f"{m}_normal", "unit surface normal at the map's first hit "
                                                     "(RGB float; Fresnel at the entry point)"))
            self.tex_doc[f"dt_{m}_normal"] = {"what": "entry normals (RGB32F)", "filter": "any (texelFetch)"}
        for typ, name, doc in (("m4", "view_proj", "world (mm) -> clip matrix the map was rendered with"),
                               ("f3", "origin", "light position (perspective) or a point on the near plane (directional), mm"),
                               ("f3", "axis", "the map's unit viewing direction"),
                               ("float", "ortho", "1 for an orthographic (directional-light) map, 0 perspective"),
                               ("float", "far", "distance stored where the map saw nothing, mm")):
            uniforms.append(d.uniform(typ, f"dt_{m}_{name}", doc))
            self.uni_doc[f"dt_{m}_{name}"] = doc
        code.append(self.r(MAP, M=m, what=what))


# ---------------------------------------------------------------------------------------------
# terms
# ---------------------------------------------------------------------------------------------


def _vis(b: _Builder, shadows: bool, bias_name: str, front: bool = False) -> str:
    """The visibility expression; ``front``: only on the side facing the light (``nl > 0``), as
    the wrapped terms do (:func:`difftrans.render.model.front_visibility`)."""
    if not shadows:
        return "1.0"
    b.needs.add("shadow")
    vis = f"dt_shadow_visibility(s.position, s.normal, {bias_name})"
    return f"(nl > 0.0 ? {vis} : 1.0)" if front else vis


def _lambert(b: _Builder, t):
    o = t.options
    b.vec(t.name, "albedo", "diffuse albedo, linear RGB (0..1)")
    b.const("float", _upper(t.name, "bias"), o["bias"], "shadow-map depth bias, mm")
    vis = _vis(b, o["shadows"], _upper(t.name, "bias"))
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // Lambert: (albedo / pi) E max(n.l, 0) V
    float nl = dot(s.normal, inc.wi);
    return ${A} / DT_PI * inc.irradiance * (max(nl, 0.0) * $vis);
}
""", T=t.name, A=_upper(t.name, "albedo"), vis=vis))


def _wrap(b: _Builder, t):
    o = t.options
    variant = o["variant"]
    b.const("float", _upper(t.name, "bias"), o["bias"], "shadow-map depth bias, mm")
    vis = _vis(b, o["shadows"], _upper(t.name, "bias"), front=True)
    if variant == "baked":
        tn = b.table(b.luts[f"{t.name}.ramp"])
        b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // baked wrap: ramp(n.l) / pi * E * V, ramp over n.l in [-1, 1] (albedo folded in)
    float nl = dot(s.normal, inc.wi);
    $f3 f = dt_${name}_sample($f2(dt_lut_coord(nl, -1.0, 1.0, ${TN}_TEXELS_U), 0.5)).rgb * ${TN}_SCALE;
    return f / DT_PI * inc.irradiance * $vis;
}
""", T=t.name, name=b.luts[f"{t.name}.ramp"].name, TN=tn, vis=vis))
        return
    b.vec(t.name, "albedo", "diffuse albedo, linear RGB (0..1)")
    b.vec(t.name, "wrap", "per-channel wrap w: 0 = Lambert, 1 = light wraps the whole sphere")
    den = "(1.0 + w)" if variant == "wrap" else "((1.0 + w) * (1.0 + w))"
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // wrap lighting (${variant}): (albedo / pi) E max((n.l + w) / $den, 0) V, per channel
    float nl = dot(s.normal, inc.wi);
    $f3 w = ${W};
    $f3 f = max(($v3(nl) + w) / $den, $v3(0.0));
    return ${A} / DT_PI * inc.irradiance * f * $vis;
}
""", T=t.name, A=_upper(t.name, "albedo"), W=_upper(t.name, "wrap"), den=den, vis=vis,
        variant=variant))


def _transmission(b: _Builder, t):
    o = t.options
    T = t.name
    b.needs.add("depth")
    if o["thickness"] != "map":
        b.notes.append(f"{T}: the fit read the thickness from ray casts (thickness = "
                       f"{o['thickness']!r}); a game has only the depth map, which this shader uses "
                       "(expect its sampling error on top of the fit's).")
    b.const("float", _upper(T, "bias"), o["bias"], "depth bias subtracted from the thickness, mm")
    b.const("float", _upper(T, "t_max"), o["t_max"], "thickness the ramp spans (0 .. t_max), mm")
    prof = o["profile"]
    if prof == "ramp":
        lut = b.luts[f"{T}.ramp"]
        tn = b.table(lut)
        profile = b.r("dt_${name}_sample($f2(dt_lut_coord(t, 0.0, ${TM}, ${TN}_TEXELS_U), 0.5)).rgb * ${TN}_SCALE",
                      name=lut.name, TM=_upper(T, "t_max"), TN=tn)
        what = "T(t) = ramp(t) over t in [0, t_max]"
    elif prof == "exp":
        b.vec(T, "amplitude", "T(0): transmittance at zero thickness")
        b.vec(T, "sigma", "extinction sigma, 1/mm")
        profile = f"{_upper(T, 'amplitude')} * exp(-{_upper(T, 'sigma')} * t)"
        what = "T(t) = A exp(-sigma t)"
    else:
        b.vec(T, "amplitude", "A = T(0): transmittance at zero thickness")
        b.vec(T, "d", "Burley shape parameter d, mm")
        D = _upper(T, "d")
        profile = (f"0.25 * {_upper(T, 'amplitude')} * (exp(-$v3(t) / {D}) + 3.0 * "
                   f"exp(-$v3(t) / (3.0 * {D})))")
        what = "T(t) = (A/4)(exp(-t/d) + 3 exp(-t/3d))"
    fresnel = ""
    if o["fresnel"]:
        b.needs |= {"fresnel", "depth_normal"}
        fresnel = ("    $f3 n_in = dt_depth_entry_normal(s.position);\n"
                   "    trans = trans * ((1.0 - dt_fresnel(abs(dot(n_in, inc.wi)), DT_ETA))\n"
                   "                   * (1.0 - dt_fresnel(abs(dot(s.normal, s.view)), DT_ETA)));\n")
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // depth-map translucency: ${what}; L = T(t) E / pi [x entry and exit Fresnel transmittance]
    float t = dt_depth_thickness(s.position, ${B});
    $f3 trans = ${profile};
${fresnel}    return trans * inc.irradiance / DT_PI;
}
""", T=T, B=_upper(T, "bias"), profile=b.r(profile), fresnel=b.r(fresnel), what=what))
    b.filter = o["filtering"]


def _fog(b: _Builder, t):
    o = t.options
    T = t.name
    form = o["form"]
    b.const("float", _upper(T, "t_max"), o["t_max"], "view thickness the ramps span (0 .. t_max), mm")
    if form == "physical":
        b.vec(T, "sigma", "extinction sigma, 1/mm")
        b.vec(T, "inscatter", "beta: in-scattered radiance per unit irradiance, 1/sr")
        body = (f"    $f3 att = exp(-{_upper(T, 'sigma')} * t);\n"
                f"    return l0 * att + e * {_upper(T, 'inscatter')} * ($v3(1.0) - att);\n")
        what = "L0 exp(-sigma t) + E beta (1 - exp(-sigma t))"
    elif form == "ramp":
        le, li = b.luts[f"{T}.extinction"], b.luts[f"{T}.inscatter"]
        te, ti = b.table(le), b.table(li)
        body = (f"    $f3 fex = dt_{le.name}_sample($f2(dt_lut_coord(t, 0.0, {_upper(T, 't_max')}, {te}_TEXELS_U), 0.5)).rgb * {te}_SCALE;\n"
                f"    $f3 lin = dt_{li.name}_sample($f2(dt_lut_coord(t, 0.0, {_upper(T, 't_max')}, {ti}_TEXELS_U), 0.5)).rgb * {ti}_SCALE;\n"
                "    return l0 * fex + e * lin;\n")
        what = "L0 F_ex(t) + E L_in(t)/E, both ramps over t in [0, t_max]"
    else:
        lr = b.luts[f"{T}.ramp"]
        tr = b.table(lr)
        body = (f"    $f3 add = dt_{lr.name}_sample($f2(dt_lut_coord(t, 0.0, {_upper(T, 't_max')}, {tr}_TEXELS_U), 0.5)).rgb * {tr}_SCALE;\n"
                "    return l0 + e * add;\n")
        what = "L0 + E ramp(t), the ramp over t in [0, t_max]"
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // volume fog, the whole pixel: $what, E at the middle of the fog segment
    float t = s.view_thickness;
    $f3 l0 = s.backdrop;
    if (!(t > 0.0)) return l0;
    $f3 e = dt_incident(L, s.position - s.view * (0.5 * t)).irradiance;
$body}
""", T=T, body=b.r(body), what=what))


def _tsd(b: _Builder, t):
    o = t.options
    T = t.name
    b.vec(T, "albedo", "diffuse albedo, linear RGB (0..1)")
    b.const("float", _upper(T, "bias"), o["bias"], "shadow-map depth bias, mm")
    b.needs.add("tsd")
    if o["shadows"]:  # the texel irradiance pass is shadowed even without the sharp mix
        b.needs.add("shadow")
    b.tsd_term = t
    b.textures.append(b.d.texture(f"{T}_light_map", "this light's blurred irradiance in the atlas, "
                                                    "W/mm^2 (float RGB, bilinear, clamp to edge)"))
    b.tex_doc[f"dt_{T}_light_map"] = {"what": "output of dt_tsd_blur_v for this light (float RGB)",
                                      "filter": "bilinear", "address": "clamp to edge"}
    mix = ""
    if o["mix"]:
        b.vec(T, "mix", "share of the sharp (unblurred) irradiance mixed back in, per channel")
        vis = _vis(b, o["shadows"], _upper(T, "bias"))
        mix = b.r("""\
    float nl = dot(s.normal, inc.wi);
    $f3 sharp = inc.irradiance * (max(nl, 0.0) * $vis);
    diffuse = ($v3(1.0) - ${M}) * diffuse + ${M} * sharp;
""", vis=vis, M=_upper(T, "mix"))
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // texture-space diffusion: (albedo / pi) [(1 - m) blur(E)(uv) + m E max(n.l, 0) V]
    $f3 diffuse = dt_${T}_light_map_sample(s.uv).rgb;
${mix}    return ${A} / DT_PI * diffuse;
}
""", T=T, A=_upper(T, "albedo"), mix=mix))


def _preintegrated(b: _Builder, t):
    o = t.options
    T = t.name
    lut = b.luts[f"{T}.table"]
    tn = b.table(lut)
    p = b.lp.params[T]
    if o["lut"] == "profile":
        b.vec(T, "albedo", "diffuse albedo, linear RGB (informational: folded into the table)")
        if o["kernel"] == "burley":
            b.vec(T, "d", "Burley shape parameter d, mm (informational: the table was integrated from it)")
        else:
            b.notes.append(f"{T}: the table was integrated from {len(p.variances)} Gaussians "
                           "(variances mm^2, per-channel weights; see engine.json)")
    b.const("float", _upper(T, "kappa_max"), o["kappa_max"], "curvature the table spans (0 .. kappa_max), 1/mm")
    b.const("float", _upper(T, "bias"), o["bias"], "shadow-map depth bias, mm")
    vis = _vis(b, o["shadows"], _upper(T, "bias"), front=True)
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // pre-integrated skin (Penner): D(n.l, kappa) / pi * E * V; concave (kappa < 0) clamps to 0
    float nl = dot(s.normal, inc.wi);
    float kappa = clamp(s.curvature, 0.0, ${K});
    $f2 uv = $f2(dt_lut_coord(nl, -1.0, 1.0, ${TN}_TEXELS_U), dt_lut_coord(kappa, 0.0, ${K}, ${TN}_TEXELS_V));
    $f3 D = dt_${name}_sample(uv).rgb * ${TN}_SCALE;
    return D / DT_PI * inc.irradiance * $vis;
}
""", T=T, K=_upper(T, "kappa_max"), TN=tn, name=lut.name, vis=vis))


_TERMS = {"lambert": _lambert, "wrap": _wrap, "transmission": _transmission, "fog": _fog,
          "tsd": _tsd, "preintegrated": _preintegrated}


# ---------------------------------------------------------------------------------------------
# texture-space diffusion passes
# ---------------------------------------------------------------------------------------------


def _tsd_passes(b: _Builder) -> str:
    t = b.tsd_term
    o = t.options
    d = b.d
    k = blur_kernel(o, b.lp.params[t.name])
    J = k.components
    lines = [f"// ---- texture-space diffusion passes ({k.kind} kernel, {J} component(s); {k.note})"]
    lines.append(d.const_array("DT_TSD_SIGMA_MM", k.sigma_mm,
                               "per component: Gaussian standard deviation per channel, mm"))
    lines.append(d.const_array("DT_TSD_WEIGHT", k.weight,
                               "per component: weight per channel (each channel sums to 1 over the components)"))
    lines.append(d.const("int", "DT_TSD_COMPONENTS", J, "Gaussian components (one separable blur each)"))
    lines.append(d.const("float", "DT_TSD_RADIUS_SIGMAS", RADIUS_SIGMAS, "taps reach this many sigma"))
    lines.append(d.const("int", "DT_TSD_MAX_RADIUS", MAX_RADIUS, "taps per side at most"))
    lines.append(d.uniform("float", "dt_tsd_texels_per_mm",
                           "texel density of the light map, texels/mm (difftrans: uv.texel_ref)"))
    b.uni_doc["dt_tsd_texels_per_mm"] = "texel density of the light map, texels/mm"
    lines.append(d.texture("tsd_irradiance", "pass-1 output: rgb = texel irradiance (numerator), "
                                             "a = normalisation weight (float RGBA)"))
    b.tex_doc["dt_tsd_irradiance"] = {"what": "output of dt_tsd_texel (float RGBA), read by dt_tsd_blur_h",
                                      "filter": "any (texelFetch)"}
    for j in range(J):
        lines.append(d.texture(f"tsd_num{j}", f"component {j}: numerator after dt_tsd_blur_h (float RGB)"))
        lines.append(d.texture(f"tsd_den{j}", f"component {j}: weight after dt_tsd_blur_h (float RGB)"))
        b.tex_doc[f"dt_tsd_num{j}"] = {"what": f"dt_tsd_blur_h(component {j}) numerator", "filter": "any (texelFetch)"}
        b.tex_doc[f"dt_tsd_den{j}"] = {"what": f"dt_tsd_blur_h(component {j}) weight", "filter": "any (texelFetch)"}
    vis = "1.0"
    if o["shadows"]:
        vis = f"dt_shadow_visibility(p, n, {_upper(t.name, 'bias')})"
    src = {"dilate": "$f4(irr, 1.0)", "normalize": "$f4(irr * chart, chart)",
           "none": "$f4(irr * chart, 1.0)"}[o["edge"]]
    lines.append(b.r(TSD_TEXEL_AND_H, vis=vis, src=b.r(src), edge=o["edge"]))
    comp = []
    for j in range(J):
        lines.append(b.r(TSD_V_COMPONENT, j=str(j)))
        comp.append(f"    dt_tsd_blur_v{j}(ij, num, den);")
    lines.append(b.r(TSD_V, calls="\n".join(comp)))
    if o["stretch"]:
        b.notes.append("tsd: the fit corrected UV stretch (blur at several texel densities, blended per "
                       "texel); the exported blur uses one density, the uniform dt_tsd_texels_per_mm "
                       "(use the atlas's median density).")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# the file
# ---------------------------------------------------------------------------------------------


def _header(lp: LoadedParams, d: Dialect) -> str:
    doc = lp.doc
    lang = "GLSL 330 core (no #version line: include it after yours)" if d.name == "glsl" else \
        "HLSL (Shader Model 5 syntax)"
    lines = [f"// difftrans export: model '{lp.name}' as {lang}.",
             f"// options: {doc.get('options', {})}"]
    for t in lp.model.terms:
        lines.append(f"// term '{t.name}': {dict(t.options)}")
    lines.append(f"// fitted on scene '{doc.get('scene', '')}' ({doc.get('scene_hash', '')}), "
                 f"versions {doc.get('versions', {})}")
    lines.append("// Units: lengths mm, irradiance W/mm^2, radiance W/(mm^2 sr), linear RGB. "
                 "dt_shade() = one light's outgoing radiance; sum it over lights.")
    return "\n".join(lines)


def shader_source(lp: LoadedParams, d: Dialect) -> ShaderSource:
    """The shader file for a loaded model in one dialect."""
    b = _Builder(lp, d)
    b.filter = "bilinear"
    b.tsd_term = None
    for t in lp.model.terms:
        if t.name not in _TERMS:
            raise ValueError(f"terms.{t.name}: no shader exporter for this term.")
        _TERMS[t.name](b, t)
        b.calls.append(f"    c += dt_term_{t.name}(s, L, inc);")
    if lp.specular:
        b.needs.add("fresnel")
    parts = [_header(lp, d), "#ifndef DT_LUT_FLOAT\n#define DT_LUT_FLOAT 0\n#endif", d.prelude()]
    consts = [d.const("float", "DT_ETA", lp.eta, "relative index of refraction of the boundary (known, not fitted)")]
    if lp.specular:
        consts.append(d.const("float", "DT_ROUGHNESS", lp.roughness, "GGX alpha of the rough dielectric boundary"))
    parts.append("// ---- fitted constants -------------------------------------------------------------\n"
                 + "\n".join(consts + b.consts))
    parts.append(b.r(STRUCTS))
    uniforms, textures, code = [], [], []
    if "shadow" in b.needs:
        b.light_map("shadow", "shadow", False, uniforms, textures, code)
        code.append(b.r(VISIBILITY))
    if "depth" in b.needs:
        b.light_map("depth", "translucency depth", "depth_normal" in b.needs, uniforms, textures, code)
        code.append(b.r(THICKNESS, filter=b.filter))
        if "depth_normal" in b.needs:
            code.append(b.r(ENTRY_NORMAL))
    if uniforms:
        parts.append("// ---- light-space map uniforms ------------------------------------------------------\n"
                     + "\n".join(uniforms))
    parts += textures + b.textures + code
    if "fresnel" in b.needs:
        parts.append(b.r(FRESNEL))
    if lp.specular:
        parts.append(b.r(SPECULAR))
    parts += b.code
    if b.tsd_term is not None:
        parts.append(_tsd_passes(b))
    spec = "    c += dt_specular(s.normal, inc.wi, s.view) * inc.irradiance;\n" if lp.specular else ""
    parts.append(b.r("""\
// ---- the shading function ------------------------------------------------------------------
$f3 dt_shade(DtSurface s, DtLight L) {
    // outgoing radiance of this surface sample for light L, W/(mm^2 sr)
    DtIncident inc = dt_incident(L, s.position);
    $f3 c = $v3(0.0);
$calls
$spec    return c;
}
""", calls="\n".join(b.calls), spec=spec))
    entry = {"dt_shade": "DtSurface, DtLight -> radiance (RGB)"}
    if b.tsd_term is not None:
        entry.update({"dt_tsd_texel": "atlas pass 1 (per texel): point, normal, chart mask, light -> RGBA",
                      "dt_tsd_blur_h": "atlas pass 2 (per component j): texel -> numerator, weight",
                      "dt_tsd_blur_v": "atlas pass 3: texel -> blurred irradiance (the light map)"})
    b.uni_doc["dt_light"] = "DtLight (passed to dt_shade / dt_tsd_texel by the caller)"
    return ShaderSource(d.name, "\n".join(parts).rstrip() + "\n", b.tex_doc, b.uni_doc, entry, b.notes)


def shader_interface(src: ShaderSource, lp: LoadedParams, filename: str) -> dict:
    """The ``<dialect>.json`` document describing a generated file's interface."""
    return {"format": "difftrans-shader", "version": 1, "dialect": src.dialect, "file": filename,
            "model": lp.name, "entry_points": src.entry_points, "textures": src.textures,
            "uniforms": src.uniforms, "defines": {"DT_LUT_FLOAT": "1 when binding the EXR tables "
                                                                  "(default 0: the PNG16 tables)"},
            "notes": src.notes,
            "conventions": {"units": "mm, W/mm^2, W/(mm^2 sr), linear RGB",
                            "light_maps": "R32F distance from the light (radial; planar for directional)",
                            "vertical": "GLSL: map row 0 at ndc y = -1; HLSL: row 0 at ndc y = +1",
                            "tables": "bilinear, clamp to edge; row 0 = v = 0"}}
