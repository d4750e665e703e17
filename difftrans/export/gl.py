"""One GL harness for the exported GLSL: a headless moderngl context (EGL, GL ≥ 3.3 core; Mesa
llvmpipe on a CPU-only machine) set up once with everything a model's shader reads, shared by the
GL check (:mod:`difftrans.export.glcheck`: one light, compared with JAX) and the GLSL benchmark
(:mod:`difftrans.bench.glsl`: every light of a frame, timed).

:class:`GLScene` exports a loaded model (``glsl`` + ``textures``) into a temporary folder as a user
would, compiles the *written* shader with the harness ``main`` programs below, binds the *written*
tables (the EXRs with ``DT_LUT_FLOAT 1``, or the 16-bit PNGs as UNORM16 textures), uploads the very
G-buffer the JAX model reads (position, normal, view, uv, curvature, local thickness, mask; fog:
view thickness and backdrop) as float textures, and per light its depth/shadow maps with their
matrices and the light as uniforms. What each term needs bound comes from its kind's ``gl`` hook
(:class:`~difftrans.render.term.GLNeeds`), never from its name. A texture-space term's atlas
passes (texel irradiance → one horizontal pass per kernel component → the vertical pass; and, where
its ``GLNeeds.component_maps`` asks, one light map per component) run as GL passes
(:meth:`GLScene.atlas`) before the screen pass (:meth:`GLScene.draw`); a translucent shadow map's
entry uvs (``GLNeeds.entry_uv``) are bound with the depth map. A term with a
screen-space post stage (its ``GLNeeds.screen_post``, e.g. separable SSS) is left out of
``dt_shade``: :meth:`GLScene.draw` first draws it alone into a float target, runs its pass entry
points in turn (each reading the previous target and a linear-depth/coverage target), and adds the
last target to the screen pass (:meth:`GLScene.post`).

Orientation: difftrans screen images and light-space maps have row 0 at the top; a GL render
target stores row 0 at the bottom, so screen buffers and maps are uploaded flipped (a map as GL
would have rendered it) and read-back images are flipped back. UV-space maps and tables are
uploaded in file order (row i at v = (i + ½)/N).
"""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np

from ..errors import EnvironmentProblem, FieldError
from ..paramsfile import LoadedParams
from ..render.separable import blur_kernel
from ..render.term import GLNeeds
from .exporter import export_loaded, shader_filename
from .textures import read_png16, read_texture

__all__ = ["gl_context", "gl_available", "GLProgram", "GLScene", "texture", "map_textures",
           "exported_program", "needs_of", "shader_passes", "HARNESS_MAIN", "TEXEL_MAIN", "H_MAIN", "V_MAIN",
           "POST_MAIN", "ADD_MAIN"]

_VS = "#version 330 core\nin vec2 in_pos;\nvoid main() { gl_Position = vec4(in_pos, 0.0, 1.0); }\n"

HARNESS_MAIN = """
// ---- difftrans GL harness: one G-buffer sample per fragment ----
uniform sampler2D g_position;
uniform sampler2D g_normal;
uniform sampler2D g_view;
uniform sampler2D g_uv;
uniform sampler2D g_misc;      // r: mask, g: curvature, b: view thickness, a: local thickness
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
    s.local_thickness = misc.a;
    s.backdrop = bd;
    frag = vec4(dt_shade(s, dt_light), 1.0);
}
"""

TEXEL_MAIN = """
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

H_MAIN = """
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

V_MAIN = """
out vec4 frag;
void main() { frag = vec4(dt_tsd_blur_v(ivec2(gl_FragCoord.xy)), 1.0); }
"""

#: one kernel component's own light map (``GLNeeds.component_maps``: ``dt_tsd_component``)
C_MAIN = """
uniform int g_component;
out vec4 frag;
void main() { frag = vec4(dt_tsd_component(g_component, ivec2(gl_FragCoord.xy)), 1.0); }
"""

#: one screen-space post pass (``$entry``: a :class:`~difftrans.render.term.GLPost` entry point)
POST_MAIN = """
out vec4 frag;
void main() { frag = vec4($entry(ivec2(gl_FragCoord.xy)), 1.0); }
"""

#: adds a post chain's last target to the frame (drawn with ONE, ONE blending)
ADD_MAIN = """
uniform sampler2D g_add;
out vec4 frag;
void main() { frag = vec4(texelFetch(g_add, ivec2(gl_FragCoord.xy), 0).rgb, 1.0); }
"""

_CTX = None


def gl_context():
    """The shared headless context (EGL; GL ≥ 3.3 core); EnvironmentProblem naming the GL
    driver when none can be made."""
    global _CTX
    if _CTX is None:
        import moderngl

        try:
            ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
        except Exception as exc:  # noqa: BLE001 - the driver's own error, kept in the message
            raise EnvironmentProblem("GL driver", f"no headless OpenGL 3.3 context ({exc}); install "
                                     "Mesa's EGL and DRI drivers (libegl1, libgl1-mesa-dri) or run "
                                     "where a GPU driver is present.") from exc
        _CTX = ctx
        _CTX.gc_mode = "auto"  # release GL objects with their Python handles
    return _CTX


def gl_available() -> tuple[bool, str]:
    """(True, renderer) when a headless GL ≥ 3.3 context can be created, else (False, reason)."""
    try:
        ctx = gl_context()
        return True, str(ctx.info.get("GL_RENDERER", "?"))
    except Exception as exc:  # noqa: BLE001 - any driver/import failure means "no GL here"
        return False, f"{type(exc).__name__}: {exc}"


class GLProgram:
    """A compiled harness program over the exported code; each sampler keeps a fixed texture unit,
    so it can be re-bound per light."""

    def __init__(self, ctx, code: str, main: str, lut_float: bool):
        src = f"#version 330 core\n#define DT_LUT_FLOAT {1 if lut_float else 0}\n{code}\n{main}"
        self.ctx = ctx
        self.prog = ctx.program(vertex_shader=_VS, fragment_shader=src)
        self.vbo = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], "f4").tobytes())
        self.vao = ctx.vertex_array(self.prog, [(self.vbo, "2f", "in_pos")])
        self.units: dict[str, int] = {}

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
        if not self.has(name):
            return
        if name not in self.units:
            self.units[name] = len(self.units)
            self.prog[name].value = self.units[name]
        tex.use(location=self.units[name])

    def bind_all(self, textures: dict):
        for name, tex in textures.items():
            self.bind(name, tex)

    def light(self, la):
        self.set("dt_light.kind", np.asarray(la.kind, np.int32))
        for f in ("position", "direction", "intensity", "cutoff", "beam"):
            self.set(f"dt_light.{f}", np.asarray(getattr(la, f), np.float32))

    def light_map(self, prefix: str, lm, tex: dict):
        self.bind(f"dt_{prefix}_map", tex["depth"])
        if "normal" in tex:
            self.bind(f"dt_{prefix}_normal", tex["normal"])
        if "uv" in tex:
            self.bind(f"dt_{prefix}_uv", tex["uv"])
        self.set(f"dt_{prefix}_view_proj", np.asarray(lm.view_proj, np.float32))
        for f in ("origin", "axis", "ortho", "far"):
            self.set(f"dt_{prefix}_{f}", np.asarray(getattr(lm, f), np.float32))

    def draw(self):
        self.vao.render(vertices=3)


def texture(ctx, arr, *, flip=False, linear=False, dtype="f4"):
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


def map_textures(ctx, lm, normal: bool, uv: bool = False) -> dict:
    """A light-space map's depth (and entry-normal, entry-uv) textures, stored as GL renders them."""
    out = {"depth": texture(ctx, np.asarray(lm.depth), flip=True)}
    if normal:
        out["normal"] = texture(ctx, np.asarray(lm.normal), flip=True)
    if uv:
        if lm.uv is None:
            raise FieldError("depth_map.uv", "the exported shader reads the entry-point uv of the "
                             "translucent shadow map; rebuild the light maps (their cache rev 2).")
        out["uv"] = texture(ctx, np.asarray(lm.uv), flip=True)
    return out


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
                tables[e["sampler"]] = texture(ctx, read_texture(folder, e, "exr"), linear=True)
            else:
                tables[e["sampler"]] = texture(ctx, read_png16(os.path.join(folder, e["png"]))[..., :3],
                                               linear=True, dtype="nu2")
    return code, tables


def needs_of(model) -> GLNeeds:
    """The union of a model's terms' :class:`GLNeeds` (``game_options`` per term stay with the terms)."""
    got = [t.spec.gl(t) for t in model.terms]
    return GLNeeds(depth_map=any(g.depth_map for g in got), depth_normal=any(g.depth_normal for g in got),
                   shadow_ties=any(g.shadow_ties for g in got),
                   nearest_depth_ties=any(g.nearest_depth_ties for g in got),
                   texture_space=any(g.texture_space for g in got),
                   entry_uv=any(g.entry_uv for g in got),
                   component_maps=any(g.component_maps for g in got))


def shader_passes(model) -> frozenset:
    """The passes the model's *exported shader* reads: the model's own plus the depth map where
    a term's shader computes thickness from it (e.g. a fit on ray-cast thickness)."""
    return model.passes | ({"depth_map"} if needs_of(model).depth_map else frozenset())


def _screen_textures(ctx, buffers) -> dict:
    s = buffers.screen
    mask = np.asarray(s.mask, np.float32)
    uv2 = np.asarray(s.uv, np.float32)
    curv = np.asarray(s.curvature, np.float32) if s.curvature is not None else np.zeros_like(mask)
    local = (np.asarray(s.local_thickness, np.float32) if s.local_thickness is not None
             else np.zeros_like(mask))
    thick = np.zeros_like(mask)
    if buffers.view_thickness is not None:
        thick = np.asarray(buffers.view_thickness.thickness * buffers.view_thickness.valid, np.float32)
    return {"g_position": texture(ctx, np.asarray(s.position), flip=True),
            "g_normal": texture(ctx, np.asarray(s.normal), flip=True),
            "g_view": texture(ctx, np.asarray(s.view), flip=True),
            "g_uv": texture(ctx, np.concatenate([uv2, np.zeros_like(uv2[..., :1])], -1), flip=True),
            "g_misc": texture(ctx, np.stack([mask, curv, thick, local], -1), flip=True)}


class GLScene:
    """Everything a loaded model's exported shader reads, set up once on one view's inputs.

    Args:
        lp: the loaded model.
        inputs: a :class:`~difftrans.passes.SceneInputs` with the model's passes (plus the depth
            map, when a term's shader reads it).
        textures: ``exr`` (float tables) or ``png`` (16-bit tables × scale).
    """

    def __init__(self, lp: LoadedParams, inputs, textures: str = "exr"):
        import jax
        import moderngl

        if textures not in ("exr", "png"):
            raise FieldError("textures", f"use 'exr' or 'png', got {textures!r}.")
        self.lp, self.inputs = lp, inputs
        self.ctx = ctx = gl_context()
        self.renderer = str(ctx.info.get("GL_RENDERER", "?"))
        self.needs = needs = needs_of(lp.model)
        self.code, tables = exported_program(ctx, lp, textures)
        buffers = inputs.buffers
        self.n_lights = int(np.asarray(inputs.lights.light.kind).shape[0])
        self.lights = [jax.tree.map(lambda x, i=i: x[i], inputs.lights) for i in range(self.n_lights)]
        if needs.depth_map and self.lights[0].depth_map is None:
            raise FieldError("inputs", "the exported shader reads the light's depth map; build the inputs "
                             "with the 'depth_map' pass as well (model.passes | {'depth_map'}).")
        mask = np.asarray(buffers.screen.mask, np.float32)
        self.hk, self.wk = mask.shape
        self.supersample = int(buffers.screen.supersample)
        self.is_fog = lp.model.over_backdrop
        self._maps: dict = {}
        self.screen = GLProgram(ctx, self.code, HARNESS_MAIN, textures == "exr")
        self.screen_textures = _screen_textures(ctx, buffers) | tables
        self.screen.set("g_fog", np.int32(1 if self.is_fog else 0))
        self.zero_backdrop = texture(ctx, np.zeros((self.hk, self.wk, 3), np.float32))
        self.out = ctx.texture((self.wk, self.hk), 4, dtype="f4")
        self.fbo = ctx.framebuffer(color_attachments=[self.out])
        self.tsd = None
        term = next((t for t in lp.model.terms if t.spec.gl(t).texture_space), None)
        if term is not None:
            uv = buffers.uv
            n, m = (int(x) for x in np.asarray(uv.mask).shape[:2])
            kernel = blur_kernel(term.options, lp.params[term.name])
            tpm = np.float32(float(uv.texel_ref))
            p1 = GLProgram(ctx, self.code, TEXEL_MAIN, True)
            irr = ctx.texture((m, n), 4, dtype="f4")
            hs = []
            for j in range(kernel.components):
                ph = GLProgram(ctx, self.code, H_MAIN, True)
                ph.set("dt_tsd_texels_per_mm", tpm)
                ph.set("g_component", np.int32(j))
                num, den = ctx.texture((m, n), 4, dtype="f4"), ctx.texture((m, n), 4, dtype="f4")
                hs.append((ph, num, den, ctx.framebuffer(color_attachments=[num, den])))
            pv = GLProgram(ctx, self.code, V_MAIN, True)
            pv.set("dt_tsd_texels_per_mm", tpm)
            lmap = ctx.texture((m, n), 4, dtype="f4")
            lmap.filter = (moderngl.LINEAR, moderngl.LINEAR)
            lmap.repeat_x = lmap.repeat_y = False
            self.tsd = {"term": term, "kernel": kernel, "texels_per_mm": float(tpm), "p1": p1,
                        "uv_tex": {"g_uv_position": texture(ctx, np.asarray(uv.position)),
                                   "g_uv_normal": texture(ctx, np.asarray(uv.normal)),
                                   "g_uv_mask": texture(ctx, np.asarray(uv.mask))},
                        "irr": irr, "fbo1": ctx.framebuffer(color_attachments=[irr]), "hs": hs,
                        "pv": pv, "lmap": lmap, "fbov": ctx.framebuffer(color_attachments=[lmap]),
                        "size": (m, n), "comps": []}
            if needs.component_maps:  # one light map per component (translucent shadow maps)
                for j in range(kernel.components):
                    pc = GLProgram(ctx, self.code, C_MAIN, True)
                    pc.set("dt_tsd_texels_per_mm", tpm)
                    pc.set("g_component", np.int32(j))
                    ctex = ctx.texture((m, n), 4, dtype="f4")
                    ctex.filter = (moderngl.LINEAR, moderngl.LINEAR)
                    ctex.repeat_x = ctex.repeat_y = False
                    self.tsd["comps"].append((pc, ctex, ctx.framebuffer(color_attachments=[ctex])))

        self.posts = self._post_chains(lp, buffers, textures == "exr")

    def _post_chains(self, lp: LoadedParams, buffers, lut_float: bool) -> list:
        """Per term with screen-space post passes (its kind's ``GLNeeds.screen_post``): a program
        drawing only that term (``dt_term_<name>``, left out of ``dt_shade``) into a float target,
        and one program and target per pass, each reading the previous target."""
        import moderngl

        ctx, chains = self.ctx, []
        for t in lp.model.terms:
            post = t.spec.gl(t).screen_post
            if post is None:
                continue
            call = f"dt_term_{t.name}(s, dt_light, dt_incident(dt_light, s.position))"
            if HARNESS_MAIN.count("dt_shade(s, dt_light)") != 1:
                raise RuntimeError("HARNESS_MAIN: the post-term program replaces its one dt_shade call.")
            first = GLProgram(ctx, self.code, HARNESS_MAIN.replace("dt_shade(s, dt_light)", call),
                              lut_float)
            first.set("g_fog", np.int32(0))

            def target():
                tex = ctx.texture((self.wk, self.hk), 4, dtype="f4")
                tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
                return tex, ctx.framebuffer(color_attachments=[tex])

            stages = []
            for entry in post.entries:
                pr = GLProgram(ctx, self.code, POST_MAIN.replace("$entry", entry), lut_float)
                if post.focal:
                    pr.set(post.focal, np.float32(np.asarray(buffers.screen.focal)))
                stages.append((pr,) + target())
            chains.append({"term": t, "post": post, "first": first, "target": target(),
                           "stages": stages})
        if chains:
            s = buffers.screen
            mask = np.asarray(s.mask, np.float32)
            depth = np.asarray(s.depth, np.float32) * mask
            self.post_depth = texture(ctx, np.stack([depth, mask, np.zeros_like(mask)], -1), flip=True)
            self.add = GLProgram(ctx, "", ADD_MAIN, lut_float)
        return chains

    # ---- per light ---------------------------------------------------------------------
    def maps(self, i: int) -> dict:
        """Light ``i``'s shadow / depth map textures (uploaded once)."""
        if i not in self._maps:
            la = self.lights[i]
            ctx = self.ctx
            self._maps[i] = {
                "shadow": map_textures(ctx, la.shadow_map, False) if la.shadow_map is not None else None,
                "depth": (map_textures(ctx, la.depth_map, self.needs.depth_normal, self.needs.entry_uv)
                          if la.depth_map is not None else None),
                "backdrop": (texture(ctx, np.asarray(la.backdrop, np.float32), flip=True)
                             if la.backdrop is not None else self.zero_backdrop)}
        return self._maps[i]

    def atlas(self, i: int, read: bool = False) -> dict:
        """Run the texture-space passes for light ``i`` into the light-map texture; ``read``: also
        return the pass-1 output [N, N, 4] and the blurred map [N, N, 3] as arrays."""
        import moderngl

        t, la, mp = self.tsd, self.lights[i], self.maps(i)
        ctx = self.ctx
        ctx.disable(moderngl.BLEND)
        t["fbo1"].use()
        t["p1"].bind_all(t["uv_tex"])
        t["p1"].light(la.light)
        if mp["shadow"] is not None:
            t["p1"].light_map("shadow", la.shadow_map, mp["shadow"])
        t["p1"].draw()
        for ph, _, _, fbo in t["hs"]:
            fbo.use()
            ph.bind("dt_tsd_irradiance", t["irr"])
            ph.draw()
        t["fbov"].use()
        for j, (_, num, den, _) in enumerate(t["hs"]):
            t["pv"].bind(f"dt_tsd_num{j}", num)
            t["pv"].bind(f"dt_tsd_den{j}", den)
        t["pv"].draw()
        for pc, _, fbo in t["comps"]:
            fbo.use()
            for j, (_, num, den, _) in enumerate(t["hs"]):
                pc.bind(f"dt_tsd_num{j}", num)
                pc.bind(f"dt_tsd_den{j}", den)
            pc.draw()
        out = {"texture": t["lmap"], "kernel": t["kernel"], "components": [c[1] for c in t["comps"]]}
        if read:
            m, n = t["size"]
            out["irradiance"] = np.frombuffer(t["fbo1"].read(components=4, dtype="f4"), "f4").reshape(n, m, 4)
            out["blurred"] = np.frombuffer(t["fbov"].read(components=4, dtype="f4"), "f4").reshape(n, m, 4)[..., :3]
            out["component_maps"] = [np.frombuffer(fbo.read(components=4, dtype="f4"), "f4")
                                     .reshape(n, m, 4)[..., :3] for _, _, fbo in t["comps"]]
        return out

    def post(self, i: int, light_map=None) -> list:
        """Light ``i``'s screen-space post chains: each post term drawn into its own target, then
        its passes in turn; returns the last target of each chain."""
        import moderngl

        out = []
        for ch in self.posts:
            self.ctx.disable(moderngl.BLEND)
            ch["target"][1].use()
            self._bind(ch["first"], i, light_map)
            ch["first"].draw()
            prev, post = ch["target"][0], ch["post"]
            for pr, tex, fbo in ch["stages"]:
                fbo.use()
                pr.bind(post.input, prev)
                if post.depth:
                    pr.bind(post.depth, self.post_depth)
                pr.draw()
                prev = tex
            out.append(prev)
        return out

    def draw(self, i: int, light_map=None, blend: bool = False, components=None):
        """The screen pass of light ``i`` into :attr:`fbo` (``blend``: added to what is there),
        after the post terms' chains (:meth:`post`), whose outputs are added to it;
        ``light_map``: the texture-space term's light map (default: the GL passes' output);
        ``components``: its per-component light maps (``GLNeeds.component_maps``; default: the
        GL passes' outputs)."""
        import moderngl

        ctx = self.ctx
        posted = self.post(i, light_map)
        self.fbo.use()
        if blend:
            ctx.enable(moderngl.BLEND)
            ctx.blend_func = moderngl.ONE, moderngl.ONE
        else:
            ctx.disable(moderngl.BLEND)
        self._bind(self.screen, i, light_map, components)
        self.screen.draw()
        if posted:
            ctx.enable(moderngl.BLEND)
            ctx.blend_func = moderngl.ONE, moderngl.ONE
            for tex in posted:
                self.add.bind("g_add", tex)
                self.add.draw()
            if not blend:
                ctx.disable(moderngl.BLEND)

    def _bind(self, pr: GLProgram, i: int, light_map=None, components=None):
        """Bind the G-buffer, tables, light ``i``'s uniforms and maps to a screen program
        (``components``: per-component light maps, default the GL passes' outputs)."""
        la, mp = self.lights[i], self.maps(i)
        pr.bind_all(self.screen_textures)
        pr.bind("g_backdrop", mp["backdrop"])
        pr.light(la.light)
        if mp["shadow"] is not None:
            pr.light_map("shadow", la.shadow_map, mp["shadow"])
        if mp["depth"] is not None:
            pr.light_map("depth", la.depth_map, mp["depth"])
        if self.tsd is not None:
            pr.bind(f"dt_{self.tsd['term'].name}_light_map",
                    light_map if light_map is not None else self.tsd["lmap"])
            comps = components if components is not None else [c[1] for c in self.tsd["comps"]]
            for j, tex in enumerate(comps):
                pr.bind(f"dt_tsd_comp{j}", tex)

    def read(self) -> np.ndarray:
        """[Hk, Wk, 3] float32 of the render target, row 0 at the top."""
        import moderngl

        self.ctx.finish()
        data = self.fbo.read(components=4, dtype="f4")
        self.ctx.disable(moderngl.BLEND)
        return np.frombuffer(data, "f4").reshape(self.hk, self.wk, 4)[::-1, :, :3]

    def clear(self):
        self.fbo.use()
        self.fbo.clear(0.0, 0.0, 0.0, 0.0)

    def release(self):
        """Drop the GL objects (the shared context frees them with their Python handles)."""
        self.__dict__.clear()
