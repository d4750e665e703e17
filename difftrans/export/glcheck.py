"""Render the exported GLSL in a real GL driver and compare it with the JAX model, pixel by pixel.

:func:`check_model` exports a loaded model (``glsl`` + ``textures``) into a temporary folder,
compiles the *written* shader file with a small harness ``main`` in a headless moderngl context
(EGL, GL ≥ 3.3 core; Mesa llvmpipe on a CPU-only machine), binds the *written* tables (the EXRs
with ``DT_LUT_FLOAT 1``, or the 16-bit PNGs as UNORM16 textures), uploads the very G-buffer the
JAX model reads (position, normal, view, uv, curvature, mask; fog: view thickness and backdrop)
as float textures, the light's depth/shadow maps with their matrices, and the light as uniforms,
renders one light at the sub-sample resolution, box-filters like the model and compares with
``model(params, buffers, light)``.

Texture-space diffusion: with ``tsd_blur = "jax"`` the blurred light map is the JAX model's own
(FFT) blur uploaded as a float texture, so the GL image checks the final lookup, mix and every
other term to float precision; with ``tsd_blur = "gl"`` the exported passes run as GL passes
(texel irradiance → per-component horizontal pass → vertical pass) and the result also reports
(a) the GL blur against the NumPy reference of the same taps (:func:`~difftrans.export.blur.
tap_blur`, float precision) and (b) the taps against the JAX FFT blur (the kernel approximation).

Orientation: difftrans screen images and light-space maps have row 0 at the top; a GL render
target stores row 0 at the bottom, so screen buffers and maps are uploaded flipped (a map as GL
would have rendered it) and the read-back image is flipped back. UV-space maps and tables are
uploaded in file order (row i at v = (i + ½)/N).

Discontinuities: a shadow comparison within ``tie_mm`` of its threshold (or a nearest-filter tap
within 1e-4 texel of a tie) may flip between two float implementations; such pixels are counted
in ``excluded`` and left out of ``max_rel`` (``max_rel_all`` keeps them).

Differences are relative to the JAX image's maximum: ``max_rel`` over the pixels, ``mean_rel``
over the covered pixels (every pixel for fog).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from .blur import (
    blur_kernel,
    jax_light_map,
    jax_texel_irradiance,
    tap_blur,
    tap_blur_error,
    texel_source,
)
from .exporter import export_loaded, shader_filename
from .params import LoadedParams
from .textures import read_png16, read_texture

__all__ = ["GLCheckResult", "gl_context", "check_model", "gl_tsd_blur", "HARNESS_MAIN"]

_VS = "#version 330 core\nin vec2 in_pos;\nvoid main() { gl_Position = vec4(in_pos, 0.0, 1.0); }\n"

HARNESS_MAIN = """
// ---- difftrans glcheck harness: one G-buffer sample per fragment ----
uniform sampler2D g_position;
uniform sampler2D g_normal;
uniform sampler2D g_view;
uniform sampler2D g_uv;
uniform sampler2D g_misc;      // r: mask, g: curvature, b: view thickness
uniform sampler2D g_backdrop;
uniform DtLight dt_light;
uniform int g_fog;
out vec4 frag;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 misc = texelFetch(g_misc, p, 0);
    vec3 bd = texelFetch(g_backdrop, p, 0).rgb;
    if (misc.r <= 0.0) { frag = vec4(g_fog != 0 ? bd : vec3(0.0), 1.0); return; }
    DtSurface s;
    s.position = texelFetch(g_position, p, 0).xyz;
    s.normal = texelFetch(g_normal, p, 0).xyz;
    s.view = texelFetch(g_view, p, 0).xyz;
    s.uv = texelFetch(g_uv, p, 0).xy;
    s.curvature = misc.g;
    s.view_thickness = misc.b;
    s.backdrop = bd;
    frag = vec4(dt_shade(s, dt_light), 1.0);
}
"""

_TEXEL_MAIN = """
uniform sampler2D g_uv_position;
uniform sampler2D g_uv_normal;
uniform sampler2D g_uv_mask;
uniform DtLight dt_light;
out vec4 frag;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    frag = dt_tsd_texel(texelFetch(g_uv_position, p, 0).xyz, texelFetch(g_uv_normal, p, 0).xyz,
                        texelFetch(g_uv_mask, p, 0).r, dt_light);
}
"""

_H_MAIN = """
uniform int g_component;
layout(location = 0) out vec4 o_num;
layout(location = 1) out vec4 o_den;
void main() {
    vec3 n, d;
    dt_tsd_blur_h(g_component, ivec2(gl_FragCoord.xy), n, d);
    o_num = vec4(n, 1.0);
    o_den = vec4(d, 1.0);
}
"""

_V_MAIN = """
out vec4 frag;
void main() { frag = vec4(dt_tsd_blur_v(ivec2(gl_FragCoord.xy)), 1.0); }
"""

_CTX = None


def gl_context():
    """The shared headless context (EGL; GL ≥ 3.3 core)."""
    global _CTX
    if _CTX is None:
        import moderngl

        _CTX = moderngl.create_context(standalone=True, backend="egl", require=330)
        _CTX.gc_mode = "auto"  # release GL objects with their Python handles
    return _CTX


@dataclass
class GLCheckResult:
    """One GL-vs-JAX comparison (see the module docstring for the measures)."""

    model: str
    label: str
    textures: str
    tsd_blur: str
    max_rel: float
    mean_rel: float
    max_rel_all: float
    excluded: int
    pixels: int
    image_max: float
    renderer: str
    extra: dict = field(default_factory=dict)
    gl: np.ndarray | None = None
    jax: np.ndarray | None = None

    def row(self) -> dict:
        return {"model": self.model, "label": self.label, "textures": self.textures,
                "tsd_blur": self.tsd_blur, "max_rel": self.max_rel, "mean_rel": self.mean_rel,
                "max_rel_all": self.max_rel_all, "excluded": self.excluded, "pixels": self.pixels,
                "image_max": self.image_max, "renderer": self.renderer, **self.extra}


class _Pass:
    """A compiled harness program over the exported code, with texture-unit bookkeeping."""

    def __init__(self, ctx, code: str, main: str, lut_float: bool):
        src = f"#version 330 core\n#define DT_LUT_FLOAT {1 if lut_float else 0}\n{code}\n{main}"
        self.ctx = ctx
        self.prog = ctx.program(vertex_shader=_VS, fragment_shader=src)
        vbo = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], "f4").tobytes())
        self.vao = ctx.vertex_array(self.prog, [(vbo, "2f", "in_pos")])
        self.unit = 0
        self.keep = [vbo]

    def has(self, name: str) -> bool:
        try:
            self.prog[name]
        except KeyError:
            return False
        return True

    def set(self, name: str, value):
        if not self.has(name):
            return
        u = self.prog[name]
        arr = np.asarray(value)
        if arr.shape == (4, 4):
            u.write(np.ascontiguousarray(arr.astype("f4").T).tobytes())  # column-major
        elif arr.ndim == 0:
            u.value = int(arr) if arr.dtype.kind in "iu" else float(arr)
        else:
            u.value = tuple(float(x) for x in arr.reshape(-1))

    def bind(self, name: str, tex):
        self.keep.append(tex)  # the context releases GL objects with their last Python reference
        if not self.has(name):
            return
        tex.use(location=self.unit)
        self.prog[name].value = self.unit
        self.unit += 1

    def light(self, la):
        self.set("dt_light.kind", np.asarray(la.kind, np.int32))
        for f in ("position", "direction", "intensity", "cutoff", "beam"):
            self.set(f"dt_light.{f}", np.asarray(getattr(la, f), np.float32))

    def light_map(self, prefix: str, lm, tex):
        self.bind(f"dt_{prefix}_map", tex["depth"])
        if "normal" in tex:
            self.bind(f"dt_{prefix}_normal", tex["normal"])
        self.set(f"dt_{prefix}_view_proj", np.asarray(lm.view_proj, np.float32))
        for f in ("origin", "axis", "ortho", "far"):
            self.set(f"dt_{prefix}_{f}", np.asarray(getattr(lm, f), np.float32))

    def run(self, w: int, h: int, targets: int = 1) -> list[np.ndarray]:
        ctx = self.ctx
        outs = [ctx.texture((w, h), 4, dtype="f4") for _ in range(targets)]
        fbo = ctx.framebuffer(color_attachments=outs)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        self.vao.render(vertices=3)
        imgs = [np.frombuffer(fbo.read(components=4, dtype="f4", attachment=i), "f4").reshape(h, w, 4)
                for i in range(targets)]
        self.out_textures = outs
        fbo.release()
        return imgs


def exported_program(ctx, lp: LoadedParams, textures: str = "exr") -> tuple[str, dict]:
    """Export ``lp`` as GLSL and textures into a temporary folder, as a user would, and load them
    back: (shader source, {sampler name: GL texture}). ``textures``: read the EXR (float) or the
    16-bit PNG tables."""
    with tempfile.TemporaryDirectory(prefix="difftrans-glsl-") as folder:
        export_loaded(lp, "glsl", folder)
        export_loaded(lp, "textures", folder)
        with open(os.path.join(folder, shader_filename(lp.name, "glsl"))) as f:
            code = f.read()
        with open(os.path.join(folder, "textures.json")) as f:
            manifest = json.load(f)
        tables = {}
        for e in manifest["textures"]:
            if textures == "exr":
                tables[e["sampler"]] = _tex(ctx, read_texture(folder, e, "exr"), linear=True)
            else:
                tables[e["sampler"]] = _tex(ctx, read_png16(os.path.join(folder, e["png"]))[..., :3],
                                            linear=True, dtype="nu2")
    return code, tables


def _tex(ctx, arr, *, flip=False, linear=False, dtype="f4"):
    """A 2D texture from [H, W] or [H, W, C]; ``flip``: upload bottom row first (GL's row 0)."""
    import moderngl

    a = np.asarray(arr)
    if a.ndim == 2:
        a = a[..., None]
    if flip:
        a = a[::-1]
    a = np.ascontiguousarray(a.astype(np.uint16 if dtype == "nu2" else np.float32))
    t = ctx.texture((a.shape[1], a.shape[0]), a.shape[2], a.tobytes(), dtype=dtype)
    t.filter = (moderngl.LINEAR, moderngl.LINEAR) if linear else (moderngl.NEAREST, moderngl.NEAREST)
    t.repeat_x = False
    t.repeat_y = False
    return t


def _map_textures(ctx, lm, normal: bool) -> dict:
    out = {"depth": _tex(ctx, np.asarray(lm.depth), flip=True)}
    if normal:
        out["normal"] = _tex(ctx, np.asarray(lm.normal), flip=True)
    return out


def _shadow_margin(lm, p, n, bias) -> np.ndarray:
    """Smallest |distance − bias − stored depth| over the taps a PCF lookup weighs (mm)."""
    import jax.numpy as jnp

    from difftrans.render import shadowmap
    from difftrans.render.sampling import bilinear_taps

    q = p + n * (1.5 * shadowmap.texel_footprint(lm, p))[..., None]
    xy, _ = shadowmap.project(lm, q)
    d = np.asarray(shadowmap.light_distance(lm, q))[..., None]
    ix, iy, w = (np.asarray(x) for x in bilinear_taps(jnp.asarray(xy)))
    depth = np.asarray(lm.depth)
    res = depth.shape[0]
    inside = (ix >= 0) & (ix < res) & (iy >= 0) & (iy < res)
    z = np.where(inside, depth[np.clip(iy, 0, res - 1), np.clip(ix, 0, res - 1)], float(lm.far))
    return np.where(w > 0, np.abs(d - bias - z), np.inf).min(-1)


def _ties(lp: LoadedParams, buffers, light, tie_mm: float) -> np.ndarray:
    """[Hk, Wk] samples whose shadow test or nearest depth tap sits on a tie."""
    from difftrans.render import shadowmap

    s = buffers.screen
    p, n = s.position, s.normal
    tie = np.zeros(np.asarray(s.mask).shape, bool)
    for t in lp.model.terms:
        o = t.options
        shadowed = o.get("shadows", False) and (t.name != "tsd" or o.get("mix", False))
        if shadowed and light.shadow_map is not None:
            tie |= _shadow_margin(light.shadow_map, p, n, o["bias"]) < tie_mm
        if t.name == "transmission" and o.get("filtering") == "nearest" and light.depth_map is not None:
            xy, _ = shadowmap.project(light.depth_map, p)
            frac = np.asarray(xy) - np.floor(np.asarray(xy))
            tie |= (np.abs(frac - 0.5) < 1e-4).any(-1)
    return tie & (np.asarray(s.mask) > 0)


def _reference_model(lp: LoadedParams):
    """The JAX model the shader reproduces: the fitted one, except that ray-cast thickness
    (``thickness = exact | inside``) becomes the depth-map thickness a game computes."""
    from difftrans.render.registry import make_model

    if not any(t.name == "transmission" and t.options.get("thickness", "map") != "map"
               for t in lp.model.terms):
        return lp.model
    return make_model(lp.name, **(dict(lp.model.options) | {"thickness": "map"}))


def _resolve(img: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return img
    h, w = img.shape[0] // k, img.shape[1] // k
    return img.reshape(h, k, w, k, -1).mean(axis=(1, 3))


def gl_tsd_blur(ctx, code: str, term, params, buffers, light, texels_per_mm: float,
                shadow_tex=None) -> dict:
    """Run the exported texture-space passes in GL for one light.

    Returns:
        {"irradiance": [N, N, 4] pass-1 output, "blurred": [N, N, 3] light map, "texture": the
        light map as a GL texture (for the screen pass), "kernel": the exported kernel}.
    """
    import moderngl

    uv = buffers.uv
    n = int(np.asarray(uv.mask).shape[0])
    m = int(np.asarray(uv.mask).shape[1])
    kernel = blur_kernel(term.options, params)
    p1 = _Pass(ctx, code, _TEXEL_MAIN, True)
    p1.bind("g_uv_position", _tex(ctx, np.asarray(uv.position)))
    p1.bind("g_uv_normal", _tex(ctx, np.asarray(uv.normal)))
    p1.bind("g_uv_mask", _tex(ctx, np.asarray(uv.mask)))
    p1.light(light.light)
    if shadow_tex is not None:
        p1.light_map("shadow", light.shadow_map, shadow_tex)
    irr = p1.run(m, n)[0]
    irr_tex = p1.out_textures[0]
    nums, dens = [], []
    for j in range(kernel.components):
        ph = _Pass(ctx, code, _H_MAIN, True)
        ph.bind("dt_tsd_irradiance", irr_tex)
        ph.set("dt_tsd_texels_per_mm", np.float32(texels_per_mm))
        ph.set("g_component", np.int32(j))
        ph.run(m, n, targets=2)
        nums.append(ph.out_textures[0])
        dens.append(ph.out_textures[1])
    pv = _Pass(ctx, code, _V_MAIN, True)
    pv.set("dt_tsd_texels_per_mm", np.float32(texels_per_mm))
    for j in range(kernel.components):
        pv.bind(f"dt_tsd_num{j}", nums[j])
        pv.bind(f"dt_tsd_den{j}", dens[j])
    blurred = pv.run(m, n)[0]
    tex = pv.out_textures[0]
    tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    tex.repeat_x = False
    tex.repeat_y = False
    return {"irradiance": irr, "blurred": blurred[..., :3], "texture": tex, "kernel": kernel}


def check_model(lp: LoadedParams, inputs, light_index: int = 0, *, textures: str = "exr",
                tsd_blur: str = "jax", label: str = "", tie_mm: float = 1e-3,
                keep_images: bool = False) -> GLCheckResult:
    """Render the exported GLSL of ``lp`` in GL on ``inputs`` (a :class:`~difftrans.render.passes.
    SceneInputs` with the model's passes) for one light and compare with the JAX model.

    Args:
        textures: ``exr`` (float tables) or ``png`` (16-bit tables × scale).
        tsd_blur: ``jax`` (upload the JAX blurred light map) or ``gl`` (run the exported passes).
    """
    import jax

    if textures not in ("exr", "png"):
        raise ValueError(f"textures: use 'exr' or 'png', got {textures!r}.")
    if tsd_blur not in ("jax", "gl"):
        raise ValueError(f"tsd_blur: use 'jax' or 'gl', got {tsd_blur!r}.")
    ctx = gl_context()
    buffers = inputs.buffers
    light = jax.tree.map(lambda x: x[light_index], inputs.lights)
    code, tables = exported_program(ctx, lp, textures)

    needs_depth = any(t.name == "transmission" for t in lp.model.terms)
    if needs_depth and light.depth_map is None:
        raise ValueError("inputs: the exported shader reads the light's depth map; build the inputs "
                         "with the 'depth_map' pass as well (model.passes | {'depth_map'}).")
    s = buffers.screen
    k = int(s.supersample)
    mask = np.asarray(s.mask, np.float32)
    hk, wk = mask.shape
    is_fog = lp.model.over_backdrop
    extra: dict = {}
    shadow_tex = _map_textures(ctx, light.shadow_map, False) if light.shadow_map is not None else None
    depth_normal = any(t.name == "transmission" and t.options.get("fresnel") for t in lp.model.terms)
    depth_tex = _map_textures(ctx, light.depth_map, depth_normal) if light.depth_map is not None else None
    tsd_term = next((t for t in lp.model.terms if t.name == "tsd"), None)
    light_map_tex = None
    if tsd_term is not None:
        tp = lp.params[tsd_term.name]
        if tsd_blur == "jax":
            light_map_tex = _tex(ctx, jax_light_map(tsd_term, tp, buffers, light), linear=True)
        else:
            tpm = float(buffers.uv.texel_ref)
            res = gl_tsd_blur(ctx, code, tsd_term, tp, buffers, light, tpm, shadow_tex)
            light_map_tex = res["texture"]
            jirr = jax_texel_irradiance(tsd_term, tp, buffers, light)
            rgb, a = texel_source(jirr, np.asarray(buffers.uv.mask), res["kernel"].edge)
            girr = res["irradiance"]
            isc = max(float(np.abs(rgb).max()), 1e-30)
            extra["texel_irradiance_max_rel"] = float(np.abs(girr[..., :3] - rgb).max() / isc)
            taps = tap_blur(girr[..., :3], girr[..., 3], res["kernel"], tpm)
            bsc = max(float(np.abs(taps).max()), 1e-30)
            extra["blur_gl_vs_taps_max_rel"] = float(np.abs(res["blurred"] - taps).max() / bsc)
            extra["blur_gl_vs_taps_mean_rel"] = float(np.abs(res["blurred"] - taps).mean() / bsc)
            err = tap_blur_error(tsd_term, tp, buffers, light, tpm)
            extra.update({f"taps_vs_jax_{kk}": v for kk, v in err.items()})

    pr = _Pass(ctx, code, HARNESS_MAIN, textures == "exr")
    pr.bind("g_position", _tex(ctx, np.asarray(s.position), flip=True))
    pr.bind("g_normal", _tex(ctx, np.asarray(s.normal), flip=True))
    pr.bind("g_view", _tex(ctx, np.asarray(s.view), flip=True))
    uv2 = np.asarray(s.uv, np.float32)
    pr.bind("g_uv", _tex(ctx, np.concatenate([uv2, np.zeros_like(uv2[..., :1])], -1), flip=True))
    curv = np.asarray(s.curvature, np.float32) if s.curvature is not None else np.zeros_like(mask)
    thick = np.zeros_like(mask)
    if buffers.view_thickness is not None:
        thick = np.asarray(buffers.view_thickness.thickness * buffers.view_thickness.valid, np.float32)
    pr.bind("g_misc", _tex(ctx, np.stack([mask, curv, thick], -1), flip=True))
    bd = np.asarray(light.backdrop, np.float32) if light.backdrop is not None else np.zeros((hk, wk, 3), np.float32)
    pr.bind("g_backdrop", _tex(ctx, bd, flip=True))
    pr.set("g_fog", np.int32(1 if is_fog else 0))
    pr.light(light.light)
    if shadow_tex is not None:
        pr.light_map("shadow", light.shadow_map, shadow_tex)
    if depth_tex is not None:
        pr.light_map("depth", light.depth_map, depth_tex)
    if light_map_tex is not None:
        pr.bind("dt_tsd_light_map", light_map_tex)
    for sampler, tex in tables.items():
        pr.bind(sampler, tex)
    gl_samples = pr.run(wk, hk)[0][::-1, :, :3]
    gl_img = _resolve(gl_samples.astype(np.float64), k)
    ref_model = _reference_model(lp)
    ref = np.asarray(ref_model(lp.params, buffers, light), np.float64)
    if ref_model is not lp.model:  # the fit read ray-cast thickness; the shader has the depth map
        fitted = np.asarray(lp.model(lp.params, buffers, light), np.float64)
        extra["reference"] = "the same parameters with thickness = 'map' (what the shader computes)"
        extra["thickness_source_max_rel"] = float(np.abs(fitted - ref).max() / max(float(np.abs(fitted).max()), 1e-30))

    tie = _resolve(_ties(lp, buffers, light, tie_mm)[..., None].astype(np.float64), k)[..., 0] > 0
    scale = max(float(np.abs(ref).max()), 1e-30)
    diff = np.abs(gl_img - ref).max(-1) / scale
    covered = np.ones_like(diff, bool) if is_fog else _resolve(mask[..., None], k)[..., 0] > 0
    keep = ~tie
    return GLCheckResult(
        model=lp.name, label=label or lp.name, textures=textures,
        tsd_blur=tsd_blur if tsd_term is not None else "",
        max_rel=float(diff[keep].max()) if keep.any() else 0.0,
        mean_rel=float(np.abs(gl_img - ref)[covered].mean() / scale) if covered.any() else 0.0,
        max_rel_all=float(diff.max()), excluded=int(tie.sum()), pixels=int(diff.size),
        image_max=scale, renderer=ctx.info.get("GL_RENDERER", "?"), extra=extra,
        gl=gl_img if keep_images else None, jax=ref if keep_images else None)
