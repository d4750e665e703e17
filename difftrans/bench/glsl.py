"""Time a model's *exported GLSL* in a real GL driver (headless moderngl/EGL; Mesa llvmpipe on a
CPU-only machine) on the very G-buffer, light maps and lights the JAX model reads.

The set-up reuses the :mod:`difftrans.export.glcheck` harness (its fragment ``main`` over the
exported ``dt_shade``, its texture upload with the same orientation rules), but builds every
program, texture and framebuffer **once**, outside the timed region, so a timed frame is only what
a game pays per frame: for each light, update the light's uniforms and bind its shadow/depth maps,
then (texture-space diffusion) run the exported atlas passes — texel irradiance, one horizontal
pass per kernel component, the vertical pass — and the screen pass, additively blended into one
float render target; then ``glFinish`` and read the image back. The reported time is the median
over repeats after a warm-up frame (the warm-up also JIT-compiles llvmpipe's shaders).

Units: milliseconds per frame (all lights of the frame together) and per light.
"""

from __future__ import annotations

import time

import numpy as np

from ..export.glcheck import _Pass

__all__ = ["gl_available", "GLTimer", "time_glsl"]


def gl_available() -> tuple[bool, str]:
    """(True, renderer) when a headless GL ≥ 3.3 context can be created, else (False, reason)."""
    try:
        from ..export.glcheck import gl_context

        ctx = gl_context()
        return True, str(ctx.info.get("GL_RENDERER", "?"))
    except Exception as exc:  # noqa: BLE001 - any driver/import failure means "no GL here"
        return False, f"{type(exc).__name__}: {exc}"


class _Prog(_Pass):
    """A compiled harness program whose samplers keep fixed texture units (re-bindable per light,
    without the growing texture list of :class:`~difftrans.export.glcheck._Pass`)."""

    def __init__(self, ctx, code: str, main: str, lut_float: bool):
        super().__init__(ctx, code, main, lut_float)
        self.units: dict[str, int] = {}

    def bind(self, name: str, tex):
        if not self.has(name):
            return
        if name not in self.units:
            self.units[name] = len(self.units)
            self.prog[name].value = self.units[name]
        tex.use(location=self.units[name])

    def use_all(self, textures: dict):
        for name, tex in textures.items():
            self.bind(name, tex)

    def draw(self):
        self.vao.render(vertices=3)


class GLTimer:
    """The exported shader of (model, params) set up on ``inputs`` for timing.

    Args:
        model, params: a JAX model and its parameters (exported through a params document).
        inputs: a :class:`~difftrans.render.passes.SceneInputs` with the model's passes.
        eta, boundary, roughness: the scene's boundary optics (as a params.json carries them).
    """

    def __init__(self, model, params, inputs, *, eta: float = 1.3, boundary: str = "index_matched",
                 roughness: float = 0.3):
        import jax
        import moderngl

        from ..export import params_document_for, parse_params
        from ..export.blur import blur_kernel
        from ..export.glcheck import (
            _H_MAIN,
            _TEXEL_MAIN,
            _V_MAIN,
            HARNESS_MAIN,
            _map_textures,
            _tex,
            exported_program,
            gl_context,
        )

        self.ctx = ctx = gl_context()
        self.renderer = str(ctx.info.get("GL_RENDERER", "?"))
        lp = parse_params(params_document_for(model, params, eta=eta, boundary=boundary,
                                              roughness=roughness))
        code, tables = exported_program(ctx, lp, "exr")
        buffers = inputs.buffers
        s = buffers.screen
        self.n_lights = int(np.asarray(inputs.lights.light.kind).shape[0])
        self.lights = [jax.tree.map(lambda x, i=i: x[i], inputs.lights) for i in range(self.n_lights)]
        mask = np.asarray(s.mask, np.float32)
        self.hk, self.wk = mask.shape
        is_fog = lp.model.over_backdrop
        l0 = self.lights[0]
        depth_normal = any(t.name == "transmission" and t.options.get("fresnel") for t in lp.model.terms)
        self.shadow = [_map_textures(ctx, lt.shadow_map, False) if lt.shadow_map is not None else None
                       for lt in self.lights]
        self.depth = [_map_textures(ctx, lt.depth_map, depth_normal) if lt.depth_map is not None else None
                      for lt in self.lights]
        bd = [np.asarray(lt.backdrop, np.float32) if lt.backdrop is not None else None for lt in self.lights]
        self.backdrop = [_tex(ctx, b, flip=True) if b is not None else None for b in bd]
        if self.backdrop[0] is None:
            self.backdrop = [_tex(ctx, np.zeros((self.hk, self.wk, 3), np.float32))] * self.n_lights

        # ---- the screen pass ------------------------------------------------------------------
        pr = _Prog(ctx, code, HARNESS_MAIN, True)
        uv2 = np.asarray(s.uv, np.float32)
        curv = np.asarray(s.curvature, np.float32) if s.curvature is not None else np.zeros_like(mask)
        thick = np.zeros_like(mask)
        if buffers.view_thickness is not None:
            thick = np.asarray(buffers.view_thickness.thickness * buffers.view_thickness.valid, np.float32)
        self.screen_tex = {
            "g_position": _tex(ctx, np.asarray(s.position), flip=True),
            "g_normal": _tex(ctx, np.asarray(s.normal), flip=True),
            "g_view": _tex(ctx, np.asarray(s.view), flip=True),
            "g_uv": _tex(ctx, np.concatenate([uv2, np.zeros_like(uv2[..., :1])], -1), flip=True),
            "g_misc": _tex(ctx, np.stack([mask, curv, thick], -1), flip=True),
        } | tables
        pr.set("g_fog", np.int32(1 if is_fog else 0))
        self.screen = pr
        self.out = ctx.texture((self.wk, self.hk), 4, dtype="f4")
        self.fbo = ctx.framebuffer(color_attachments=[self.out])

        # ---- texture-space diffusion: the exported atlas passes ----------------------------------
        self.tsd = None
        term = next((t for t in lp.model.terms if t.name == "tsd"), None)
        if term is not None:
            uv = buffers.uv
            n, m = (int(x) for x in np.asarray(uv.mask).shape[:2])
            kernel = blur_kernel(term.options, lp.params[term.name])
            tpm = np.float32(float(uv.texel_ref))
            p1 = _Prog(ctx, code, _TEXEL_MAIN, True)
            uv_tex = {"g_uv_position": _tex(ctx, np.asarray(uv.position)),
                      "g_uv_normal": _tex(ctx, np.asarray(uv.normal)),
                      "g_uv_mask": _tex(ctx, np.asarray(uv.mask))}
            irr = ctx.texture((m, n), 4, dtype="f4")
            fbo1 = ctx.framebuffer(color_attachments=[irr])
            hs = []
            for j in range(kernel.components):
                ph = _Prog(ctx, code, _H_MAIN, True)
                ph.set("dt_tsd_texels_per_mm", tpm)
                ph.set("g_component", np.int32(j))
                num, den = ctx.texture((m, n), 4, dtype="f4"), ctx.texture((m, n), 4, dtype="f4")
                hs.append((ph, num, den, ctx.framebuffer(color_attachments=[num, den])))
            pv = _Prog(ctx, code, _V_MAIN, True)
            pv.set("dt_tsd_texels_per_mm", tpm)
            lmap = ctx.texture((m, n), 4, dtype="f4")
            lmap.filter = (moderngl.LINEAR, moderngl.LINEAR)
            lmap.repeat_x = lmap.repeat_y = False
            fbov = ctx.framebuffer(color_attachments=[lmap])
            self.tsd = {"p1": p1, "uv_tex": uv_tex, "irr": irr, "fbo1": fbo1, "hs": hs, "pv": pv,
                        "lmap": lmap, "fbov": fbov, "size": (m, n)}
        self.shadow_term = l0.shadow_map is not None
        self.depth_term = l0.depth_map is not None

    def _light(self, i: int):
        """Every pass of light ``i`` (the screen pass blends additively into the target)."""
        import moderngl

        ctx, la = self.ctx, self.lights[i]
        if self.tsd is not None:
            t = self.tsd
            ctx.disable(moderngl.BLEND)
            t["fbo1"].use()
            t["p1"].use_all(t["uv_tex"])
            t["p1"].light(la.light)
            if self.shadow[i] is not None:
                t["p1"].light_map("shadow", la.shadow_map, self.shadow[i])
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
        self.fbo.use()
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.ONE, moderngl.ONE
        pr = self.screen
        pr.use_all(self.screen_tex)
        pr.bind("g_backdrop", self.backdrop[i])
        pr.light(la.light)
        if self.shadow[i] is not None:
            pr.light_map("shadow", la.shadow_map, self.shadow[i])
        if self.depth[i] is not None:
            pr.light_map("depth", la.depth_map, self.depth[i])
        if self.tsd is not None:
            pr.bind("dt_tsd_light_map", self.tsd["lmap"])
        pr.draw()

    def frame(self, n_lights: int | None = None) -> np.ndarray:
        """Render one frame with the first ``n_lights`` lights summed; glFinish; read it back.

        Returns:
            [H, W, 3] float32 image (row 0 at the top), the sum of the lights' images.
        """
        import moderngl

        n_lights = self.n_lights if n_lights is None else n_lights
        self.fbo.use()
        self.fbo.clear(0.0, 0.0, 0.0, 0.0)
        for i in range(n_lights):
            self._light(i)
        self.ctx.finish()
        data = self.fbo.read(components=4, dtype="f4")
        self.ctx.disable(moderngl.BLEND)
        return np.frombuffer(data, "f4").reshape(self.hk, self.wk, 4)[::-1, :, :3]

    def time(self, n_lights: int | None = None, repeats: int = 5, warmup: int = 1) -> dict:
        """Median wall time of :meth:`frame` (ms) after ``warmup`` frames; ``first_ms`` is the
        first (shader-compiling) frame."""
        t0 = time.perf_counter()
        self.frame(n_lights)
        first = (time.perf_counter() - t0) * 1e3
        for _ in range(max(0, warmup - 1)):
            self.frame(n_lights)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            self.frame(n_lights)
            times.append((time.perf_counter() - t0) * 1e3)
        return {"ms": float(np.median(times)), "min_ms": float(np.min(times)), "first_ms": first,
                "repeats": int(repeats)}

    def release(self):
        """Drop the GL objects (the shared context frees them with their Python handles)."""
        self.__dict__.clear()


def time_glsl(model, params, inputs, n_lights: int = 1, repeats: int = 5, **optics) -> dict:
    """One timing of the exported shader (see :class:`GLTimer`): ``{"ms", "min_ms", "first_ms",
    "repeats", "renderer", "setup_ms"}``, ms per frame of ``n_lights`` lights."""
    t0 = time.perf_counter()
    timer = GLTimer(model, params, inputs, **optics)
    setup = (time.perf_counter() - t0) * 1e3
    out = timer.time(n_lights, repeats) | {"renderer": timer.renderer, "setup_ms": setup}
    timer.release()
    return out
