"""The study's experiments: each is a pure function of a small parameter dict that returns rows
(dicts of plain numbers and strings) for the results table. Tasks run in worker processes, so
everything here imports lazily and returns JSON-able data.

Experiments (``kind``):

* ``claim`` (:mod:`difftrans.study.claim`): one case, every light held out once: the candidates,
  ``auto``, the oracle per family, the input ceiling, Mitsuba's spp sweep, the case's costs.
* ``cost``: every study candidate's forward render per frame at ``cost_res``² (JAX, one light,
  after warm-up; :func:`difftrans.bench.timing.forward_point`) and its exported GLSL on the GL
  driver EGL finds (llvmpipe here; :func:`difftrans.bench.glsl.time_glsl`), per scene.
* ``sensitivity``: probe models fitted at several training spp and fit-view resolutions, scored
  on the same claim-resolution references: how cheap the training ground truth may be.
* ``rr_bias``: the Russian-roulette pitfall of the old study, measured
  (:func:`difftrans.truth.rr_study.measure`): rr_depth 5 against the per-medium rule and no RR.
* ``thickness``: depth-map thickness against the ray-cast entry distance (sampling error) and
  the true in-medium length (the technique's error: concavity, thin parts) per map resolution.
* ``shadowmap``: the cheapest family reading the depth map, fitted at one shadow-map resolution /
  depth bias / thickness source (map, exact entry, exact inside length).
* ``fog_encoding``: the seed's RGB8-encoded depth sums at 12–21 bits, with and without dithering.
* ``tsd_uv``: the cheapest family reading the UV atlas, with one UV layout / edge handling /
  stretch setting / atlas resolution; error overall and on the pixels next to UV seams.
* ``restarts``: per family, the spread of the held-out error over random initial guesses.

Failure-mode experiments fit with cross-validation by light and score against fixed-spp two-half
references (debiased look with its interval), at the smaller ``res`` their tasks carry.
Conventions: looks unitless; ``de`` debiased RMS ΔE*ab; ``de00`` plain CIEDE2000; times in ms
(``*_ms``) or seconds (``*_seconds``) on the machine that ran the task.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import FieldError

__all__ = ["EXPERIMENTS", "run_experiment", "probe_candidates"]


# ---------------------------------------------------------------------------------------------
def _scene(p: dict):
    from .cases import case_scene

    return case_scene(p["scene"], p.get("material", ""), p["res"])


def _cfg(p: dict, **over):
    from ..fit import FitConfig
    from ..passes import PassOptions

    kw = dict(spp=p.get("spp", 32), score_spp=p.get("score_spp", 1024), steps=p.get("steps", 200),
              passes=PassOptions(shadow_resolution=p.get("shadow_res", 256),
                                 uv_resolution=p.get("uv_res", 128)),
              folds=p.get("folds", 4), adaptive=False)
    kw.update(over)
    return FitConfig(**kw)


def probe_candidates(scene_kind: str = "object", needs: str | None = None):
    """The first study candidate of the cheapest family after the baseline, or of the cheapest
    family whose model reads the pass ``needs`` (read from the registry)."""
    from ..fit.selection import build
    from ..render.registry import scene_kind as kind_of
    from ..scene import load_scene
    from .cases import families

    sc = load_scene("skin_sphere")
    for fam in families(scene_kind, 1):
        c = fam.candidates[0]
        if fam.name == kind_of(scene_kind).baseline:
            continue
        if needs is None or needs in build(c, sc).passes:
            return c
    raise FieldError("needs", f"no registered family reads the pass {needs!r}.")


def _fit_scored(sc, cands: dict, cfg, extra_passes=frozenset()):
    """(data, lambert fit, {label: fit}) of candidate models on the folds, fixed references."""
    from ..fit.fitting import fit_model, prepare_data
    from ..fit.report import baseline_fit
    from ..render.registry import baseline_model

    passes = frozenset(extra_passes) | baseline_model(sc.kind).passes
    for m in cands.values():
        passes |= m.passes
    data = prepare_data(sc, passes, cfg)
    lam = baseline_fit(data, cfg)
    fits = {label: fit_model(m, data, cfg, desc=label, final=False) for label, m in cands.items()}
    return data, lam, fits


def _row(data, fit, lam, **extra) -> dict:
    from .claim import score_row

    return {**score_row(data.scorer, fit.scores, lam.scores),
            "ceiling": data.scorer.ceilings(lam.scores)["debiased"]["value"],
            "fit_seconds": fit.fit_seconds, **extra}


# ---------------------------------------------------------------------------------------------
def cost(p: dict) -> list[dict]:
    """Per study candidate: JAX forward and GLSL ms per frame (one light) at ``cost_res``²."""
    from ..bench import timing
    from ..bench.glsl import gl_available, time_glsl
    from ..export.gl import shader_passes
    from ..fit.selection import build
    from ..passes import PassOptions, build_inputs
    from ..render.model import prior_from_scene
    from .cases import families

    sc = _scene(p)
    sc = sc.with_lights(sc.lights[:1], heldout=[])
    prior = prior_from_scene(sc)
    popts = PassOptions(shadow_resolution=p.get("shadow_res", 512), uv_resolution=p.get("uv_res", 128))
    gl_ok, renderer = gl_available() if p.get("glsl", True) else (False, "")
    rows = []
    for fam in families(sc.kind, p.get("per_family"), p.get("families")):
        for c in fam.candidates:
            model = build(c, sc, prior)
            params = model.init(prior)
            inputs = build_inputs(sc, shader_passes(model), popts)
            row = {"experiment": "cost", "scene": p["scene"], "model": c.label, "family": fam.name,
                   "res": f"{sc.resolution[0]}x{sc.resolution[1]}", "n_params": int(model.n_params(prior))}
            fwd = timing.forward_point(model, params, inputs, p.get("repeats", 5))
            row.update(jax_ms=fwd["ms"], jax_compile_ms=fwd["compile_ms"])
            row.update(glsl_ms=float("nan"), glsl_renderer=renderer if gl_ok else "", glsl_error="")
            if gl_ok:
                try:
                    g = time_glsl(model, params, inputs, 1, p.get("repeats", 5), eta=sc.eta,
                                  boundary=sc.boundary.type, roughness=sc.boundary.roughness)
                    row.update(glsl_ms=g["ms"], glsl_renderer=g["renderer"])
                except Exception as exc:  # an export the GL harness cannot run is recorded, not fatal
                    row.update(glsl_error=f"{type(exc).__name__}: {exc}"[:200])
            rows.append(row)
            del inputs
    return rows


def sensitivity(p: dict) -> list[dict]:
    """Models fitted at each (training spp, fit-view resolution), scored at ``res`` against the
    same fixed references: the first study candidates of ``families`` (registry names), or the
    two probes without it."""
    from dataclasses import replace

    from ..fit.fitting import prepare_data
    from ..fit.report import baseline_fit
    from ..fit.selection import build
    from ..render.registry import baseline_model
    from .cases import families, fit_case_model, scene_resolution

    sc = _scene(p)
    if p.get("families"):
        probes = [f.candidates[0] for f in families(sc.kind, 1, only=tuple(p["families"]))]
    else:
        probes = [probe_candidates(), probe_candidates(needs="depth_map")]
    models = {c.label: build(c, sc) for c in probes}
    passes = baseline_model(sc.kind).passes.union(*(m.passes for m in models.values()))
    cfg = _cfg(p)
    sd = prepare_data(sc, passes, replace(cfg, spp=max(p["spp_list"])))
    lam = baseline_fit(sd, cfg)
    rows = []
    for fit_res in p["fit_res_list"]:
        small = sc.with_resolution(*scene_resolution(sc.resolution, fit_res))
        for spp in p["spp_list"]:
            fcfg = replace(cfg, spp=spp, score_spp=2, pass_spp=16)
            fd = sd if (fit_res == p["res"] and spp == max(p["spp_list"])) else prepare_data(small, passes, fcfg)
            fd = replace(fd, prior=sd.prior)
            for label, c in zip(models, probes, strict=True):
                f = fit_case_model(build(c, sc, sd.prior), fd, sd, replace(cfg, spp=spp), label)
                rows.append({"experiment": "sensitivity", "scene": p["scene"], "material": sc.material.name,
                             "model": label, "train_spp": spp, "fit_res": fit_res,
                             **_row(sd, f, lam)})
    return rows


def rr_bias(p: dict) -> list[dict]:
    """rr_depth 5 (the old study's setting) vs the per-medium rule vs no RR, on a sphere lit from
    the side: share of exactly-zero dark-half pixels, relative variance, region means over a
    no-RR reference (ratio and standard error)."""
    from ..materials import preset
    from ..scene import load_scene
    from ..truth.rr_study import NO_RR, measure
    from ..truth.settings import integrator_for

    sc = load_scene("skin_sphere", resolution=(p["rr_res"], p["rr_res"])).with_material(preset(p["material"]))
    rule = integrator_for(sc)["rr_depth"]
    rows = []
    for r in measure(sc, [5, rule, NO_RR], passes=p["passes"], ref_passes=p["ref_passes"],
                     pass_spp=p.get("pass_spp", 32)):
        row = {"experiment": "rr_bias", "scene": "skin_sphere", "material": p["material"],
               "rr_depth": str(r["rr_depth"]), "setting": ("old study (rr_depth 5)" if r["rr_depth"] == 5
                                                           else "no RR" if r["rr_depth"] == "none"
                                                           else "per-medium rule"),
               "seconds": r["seconds"], "zeros": r["zeros"], "var_dark": r["var_dark"],
               "var_bright": r["var_bright"], "rr_res": p["rr_res"]}
        for k in ("dark", "bright", "band"):
            row[f"{k}_ratio"], row[f"{k}_se"] = r[k]
        rows.append(row)
    return rows


def thickness(p: dict) -> list[dict]:
    """Depth-map thickness vs ray-cast references for the lights behind the object."""
    import jax

    from ..passes import PassOptions, build_inputs
    from ..render.shadowmap import depth_thickness

    sc = _scene(p)
    rows = []
    for res in p["shadow_res_list"]:
        si = build_inputs(sc, {"depth_map", "exact"}, PassOptions(shadow_resolution=res))
        m = np.asarray(si.buffers.screen.mask) > 0
        c = np.asarray(sc.mesh.bounding_sphere[0])
        to_cam = np.asarray(sc.camera.origin) - c
        for i, name in enumerate(si.light_names):
            lt = sc.light(name)
            pos = np.asarray(lt.position if lt.type != "directional" else -np.asarray(lt.direction) * 1e3)
            if np.dot(pos - c, to_cam) > 0:  # only lights behind the object (the technique's case)
                continue
            li = jax.tree.map(lambda x, i=i: x[i], si.lights)
            t_map = np.asarray(depth_thickness(li.depth_map, si.buffers.screen.position, 0.0))[m]
            t_ent = np.asarray(li.exact.entry_thickness)[m]
            t_in = np.asarray(li.exact.inside_length)[m]
            rows.append({"experiment": "thickness", "scene": p["scene"], "light": name,
                         "shadow_res": res, "sampling_error_mm": float(np.mean(np.abs(t_map - t_ent))),
                         "technique_error_mm": float(np.mean(np.abs(t_ent - t_in))),
                         "total_error_mm": float(np.mean(np.abs(t_map - t_in))),
                         "share_wrong_1mm": float(np.mean(np.abs(t_map - t_in) > 1.0)),
                         "mean_inside_mm": float(np.mean(t_in)), "min_inside_mm": float(np.min(t_in))})
    return rows


def shadowmap(p: dict) -> list[dict]:
    """The depth-map probe fitted at one shadow-map resolution, bias and thickness source."""
    from dataclasses import replace

    from ..fit.fitting import fit_model
    from ..passes import PassOptions
    from ..render.registry import make_model, model_options

    sc = _scene(p)
    c = probe_candidates(needs="depth_map")
    known = model_options(c.model)
    opts = dict(c.options) | {k: v for k, v in (("bias", p["bias"]), ("thickness", p.get("thickness", "map")))
                              if k in known}
    cfg = replace(_cfg(p), passes=PassOptions(shadow_resolution=p["shadow_res"],
                                              uv_resolution=p.get("uv_res", 128)))
    data, lam, _ = _fit_scored(sc, {}, cfg, make_model(c.model, None, **opts).passes)
    fit = fit_model(make_model(c.model, data.prior, **opts), data, cfg, final=False)
    return [{"experiment": "shadowmap", "scene": p["scene"], "material": sc.material.name,
             "model": c.label, "shadow_res": p["shadow_res"], "bias": p["bias"],
             "thickness": p.get("thickness", "map"), **_row(data, fit, lam)}]


def fog_encoding(p: dict) -> list[dict]:
    """RGB8-encoded depth sums vs float thickness over a deep frustum (near … far)."""
    import jax

    from .. import metrics
    from ..passes import PassOptions, build_inputs
    from ..passes.depthcode import encoded_thickness, max_depth_complexity
    from ..passes.raycast import raycaster
    from ..render import make_model, prior_from_scene

    sc = _scene(p)
    rc = raycaster(sc)
    o, d = rc.camera_rays(1)
    t_op = rc.opaque_depth(o, d)
    ts, enter = rc.volume_crossings(o, d)
    prior = prior_from_scene(sc)
    model = make_model("fog", prior, form="physical")
    si = build_inputs(sc, model.passes, PassOptions(backdrop_spp=p.get("backdrop_spp", 64)))
    params = model.init(prior)
    light = jax.tree.map(lambda x: x[0], si.lights)
    ref_img = np.asarray(model(params, si.buffers, light))
    vt = si.buffers.view_thickness
    t_float = np.asarray(vt.thickness).reshape(-1)
    valid = np.asarray(vt.valid).reshape(-1) > 0
    mask = np.asarray(si.buffers.screen.mask) > 0
    near, far = p.get("near", 1.0), p.get("far", 1.0e5)
    rows = []
    h, w = sc.resolution[1], sc.resolution[0]
    for bits in p["bits_list"]:
        for dither in (False, True):
            t_enc, overflow = encoded_thickness(ts, enter, np.where(np.isfinite(t_op), t_op, far),
                                                bits, near, far, dither)
            t_enc = np.where(valid, np.maximum(t_enc, 0.0), 0.0)
            vt2 = vt.__class__(thickness=t_enc.reshape(h, w).astype(np.float32),
                               opaque_depth=vt.opaque_depth, valid=vt.valid)
            b2 = si.buffers.__class__(screen=si.buffers.screen, view_thickness=vt2, uv=None,
                                      eta=si.buffers.eta, roughness=si.buffers.roughness,
                                      specular=si.buffers.specular)
            img = np.asarray(model(params, b2, light))
            err = (t_enc - t_float)[mask.reshape(-1)]
            levels = len(np.unique(np.round(t_enc[mask.reshape(-1)], 6)))
            rows.append({"experiment": "fog_encoding", "scene": p["scene"], "bits": bits,
                         "dither": dither, "near_mm": near, "far_mm": far,
                         "step_mm": (far - near) / (2**bits - 1),
                         "max_faces": max_depth_complexity(bits),
                         "overflow_share": float(overflow[mask.reshape(-1)].mean()),
                         "thickness_rmse_mm": float(np.sqrt(np.mean(err**2))),
                         "thickness_bias_mm": float(np.mean(err)),
                         "distinct_levels": levels,
                         "de00": float(metrics.delta_e2000_map(img, ref_img, mask)[mask].mean())})
    return rows


def tsd_uv(p: dict) -> list[dict]:
    """The UV-atlas probe with one UV layout / edge handling / stretch setting / atlas
    resolution; plain ΔE00 overall, next to UV seams and away from them."""
    from dataclasses import replace

    from .. import metrics
    from ..fit.fitting import fit_model
    from ..meshes import make_mesh
    from ..render.registry import make_model

    sc = _scene(p)
    if p.get("uv") and p["uv"] != "default":
        import trimesh

        tm = trimesh.Trimesh(sc.mesh.vertices, sc.mesh.faces, process=False)
        tm.merge_vertices()
        mesh = make_mesh(tm, source=f"{sc.mesh.source} ({p['uv']} uv)", uv_mode=p["uv"])
        sc = replace(sc, mesh=mesh, spec=sc.spec)
    c = probe_candidates(needs="uv")
    from ..render.registry import model_options

    opts = dict(c.options) | {k: p[k] for k in ("edge", "stretch") if k in model_options(c.model)}
    cfg = _cfg(p)
    data, lam, _ = _fit_scored(sc, {}, cfg, make_model(c.model, None, **opts).passes)
    fit = fit_model(make_model(c.model, data.prior, **opts), data, cfg, final=False)
    row = _row(data, fit, lam)
    # seam pixels: a texel step along u or v from the pixel's uv lands in another chart
    uvm = data.inputs.buffers.uv
    n = uvm.mask.shape[0]
    chart = np.asarray(uvm.chart)
    uv = np.asarray(data.inputs.buffers.screen.uv)
    ij = np.clip((uv * n).astype(int), 0, n - 1)
    c0 = chart[ij[..., 1], ij[..., 0]]
    seam = np.zeros(c0.shape, bool)
    for du, dv in ((2, 0), (-2, 0), (0, 2), (0, -2)):
        jj = np.clip(ij[..., 0] + du, 0, n - 1)
        ii = np.clip(ij[..., 1] + dv, 0, n - 1)
        seam |= chart[ii, jj] != c0
    mask = data.weight > 0
    seam &= mask
    de_seam, de_rest = [], []
    for img, ref in zip(fit.scores.images, data.refs, strict=True):
        de = metrics.delta_e2000_map(img, ref, data.weight)
        if seam.any():
            de_seam.append(float(np.nanmean(de[seam])))
        de_rest.append(float(np.nanmean(de[mask & ~seam])))
    row.update(experiment="tsd_uv", scene=p["scene"], material=sc.material.name, model=c.label,
               uv=p.get("uv", "default"), edge=p["edge"], stretch=p["stretch"],
               uv_res=p.get("uv_res", 128), seam_share=float(seam.sum() / max(mask.sum(), 1)),
               de00_seam=float(np.mean(de_seam)) if de_seam else float("nan"),
               de00_rest=float(np.mean(de_rest)))
    return [row]


def restarts(p: dict) -> list[dict]:
    """Random restarts of one family's first study candidate: the spread of the held-out error
    (each restart's fold fits together) and of every parameter."""
    from ..fit.fitting import fit_model
    from ..fit.selection import build
    from .cases import families

    sc = _scene(p)
    fam = families(sc.kind, 1, (p["family"],))[0]
    c = fam.candidates[0]
    cfg = _cfg(p, restarts=p["restarts"], seed=p.get("seed", 0))
    data, _, _ = _fit_scored(sc, {}, cfg.baseline(), build(c, sc).passes)
    fit = fit_model(build(c, sc, data.prior), data, cfg, final=False)
    rs = fit.restarts
    rel = [np.mean(np.asarray(v["std"]) / np.maximum(np.abs(np.asarray(v["mean"])), 1e-6))
           for v in rs["params"].values()]
    return [{"experiment": "restarts", "scene": p["scene"], "material": sc.material.name,
             "model": c.label, "family": fam.name, "restarts": rs["count"],
             "de00_min": rs["heldout_delta_e00_min"], "de00_max": rs["heldout_delta_e00_max"],
             "de00_std": rs["heldout_delta_e00_std"], "de00": fit.heldout_mean["delta_e00_mean"],
             "param_rel_spread": float(np.mean(rel)) if rel else 0.0}]


def _claim(p: dict) -> list[dict]:
    from .claim import claim

    return claim(p)


EXPERIMENTS = {"claim": _claim, "cost": cost, "sensitivity": sensitivity, "rr_bias": rr_bias,
               "thickness": thickness, "shadowmap": shadowmap, "fog_encoding": fog_encoding,
               "tsd_uv": tsd_uv, "restarts": restarts}


def run_experiment(kind: str, params: dict) -> list[dict]:
    """Run one experiment and stamp its rows with the wall time it took."""
    if kind not in EXPERIMENTS:
        raise FieldError("experiment", f"unknown kind {kind!r}; known: {', '.join(EXPERIMENTS)}.")
    t0 = time.perf_counter()
    rows = EXPERIMENTS[kind](dict(params))
    secs = time.perf_counter() - t0
    for r in rows:
        r.setdefault("task_seconds", secs)
    return rows
