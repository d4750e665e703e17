"""BENCHMARKS.md and its chart, generated from a ``difftrans bench`` JSON (nothing measured here).

:func:`write_markdown` writes the document and ``benchmarks/time_vs_resolution.png`` beside it;
hand-written notes (profiling findings, optimisations with before/after numbers) live in
``benchmarks/NOTES.md`` and are copied into the document, so rerunning the benchmark on a quiet
machine regenerates every table without losing them.

Units: ms per frame, ns per pixel per light, seconds for fits and path tracing, MiB.
"""

from __future__ import annotations

import json
import os

from ..errors import FieldError

__all__ = ["write_markdown", "load_result", "markdown", "plot_time_vs_resolution", "NOTES_FILE",
           "CHART_FILE"]

NOTES_FILE = os.path.join("benchmarks", "NOTES.md")
CHART_FILE = os.path.join("benchmarks", "time_vs_resolution.png")


def _f(x, nd: int = 2) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    ax = abs(x)
    if ax >= 1000:
        return f"{x:,.0f}"
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 10:
        return f"{x:.1f}"
    return f"{x:.{nd}f}"


def _table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r if isinstance(r, str) else _f(r) for r in row) + " |" for row in rows]
    return "\n".join(lines)


def _machine(r: dict) -> str:
    m = r["machine"]
    rows = [["CPU", m.get("cpu")], ["cores (usable)", f"{m.get('cores')} ({m.get('cores_usable')})"],
            ["RAM", f"{m.get('ram_gib')} GiB"], ["OS", m.get("os")], ["Python", m.get("python")],
            ["JAX / jaxlib", f"{m.get('jax')} / {m.get('jaxlib')} ({m.get('jax_backend')})"],
            ["Mitsuba", f"{m.get('mitsuba')} ({m.get('mitsuba_variant')})"],
            ["GL (GLSL peer)", m.get("gl_renderer") or f"unavailable: {r['glsl_status'].get('reason')}"],
            ["moderngl", m.get("moderngl")],
            ["GPU", m.get("gpu") or "none (no GPU table: no device was available to this run)"],
            ["load average at start / end", f"{m.get('load_average')} / {m.get('load_average_end')}"]]
    return _table(["", ""], [[str(a), str(b)] for a, b in rows])


def _forward(r: dict) -> str:
    cfg = r["config"]
    res_list = cfg["resolutions"]
    header = ["model"] + [f"{s}² JAX" for s in res_list] + [f"{s}² GLSL" for s in res_list
                                                               if _has_gl(r, s)]
    rows = []
    for name, m in r["models"].items():
        fwd = {p["res"]: p["ms"] for p in m["forward"]["by_resolution"]}
        gl = {p["res"]: p["ms"] for p in (m["glsl"] or {}).get("by_resolution", [])}
        rows.append([name] + [fwd.get(s) for s in res_list] + [gl.get(s) for s in res_list if _has_gl(r, s)])
    return _table(header, rows)


def _has_gl(r: dict, res: int) -> bool:
    return any(p["res"] == res for m in r["models"].values() for p in (m["glsl"] or {}).get("by_resolution", []))


def _scaling(r: dict) -> str:
    cfg = r["config"]
    lres = cfg["lights_res"]
    header = (["model", "ns/pixel/light (largest)", "pixels exponent"]
              + [f"{n} lights ms (per light)" for n in cfg["lights"]] + ["lights exponent",
                                                                          "GLSL pixels exp.", "GLSL lights exp."])
    rows = []
    for name, m in r["models"].items():
        f = m["forward"]
        big = f["by_resolution"][-1]
        per = [f"{_f(p['ms'])} ({_f(p['ms_per_light'])})" for p in f["by_lights"]]
        g = m["glsl"] or {}
        rows.append([name, big["ns_per_pixel_light"], f["pixels_exponent"], *per, f["lights_exponent"],
                     g.get("pixels_exponent"), g.get("lights_exponent")])
    return (f"Forward time against pixels (1 light, {cfg['resolutions'][0]}²…{cfg['resolutions'][-1]}²) "
            f"and against lights batched in one `render_lights` call ({lres}²); an exponent is the "
            "log-log slope (1.00 = linear).\n\n" + _table(header, rows))


def _vg(r: dict) -> str:
    header = ["model", "params", "forward ms", "value+grad ms", "ratio", "forward compile ms",
              "value+grad compile ms"]
    rows = []
    for name, m in r["models"].items():
        v = m["value_and_grad"]
        rows.append([name, m["n_params"], v["forward_ms"], v["ms"], v["ratio"], v["forward_compile_ms"],
                     v["compile_ms"]])
    v0 = next(iter(r["models"].values()))["value_and_grad"]
    return (f"`jax.value_and_grad` of the fitting loss (log loss, {v0['res']}², {v0['lights']} lights) "
            "against the forward render on the same inputs, timed alternately.\n\n" + _table(header, rows))


def _fit(r: dict) -> str:
    fit = r.get("fit")
    if not fit:
        return "(no fits measured)"
    header = ["model", "optimizer", "fit s", "first step s (compile)", "steps", "converged", "ms/step",
              "loss start → end", "held-out ΔE00"]
    rows = []
    for name, fits in fit["models"].items():
        for opt, f in fits.items():
            rows.append([name, opt, f["seconds"], f["compile_seconds"], f["steps"], f["converged"],
                         f["ms_per_step"], f"{f['initial_loss']:.3g} → {f['final_loss']:.3g}",
                         f["heldout_delta_e00"]])
    return (f"`fit_model` on {fit['res']}² with {fit['lights']} lights ({fit['train_lights']} trained, "
            f"the rest held out), step budget {fit['step_budget']}, default tolerance. Ground truth "
            f"({fit['spp']} spp training, {fit['score_spp']} spp scoring) took "
            f"{fit['truth_seconds']:.1f} s (0 when it came from the render cache) and is **not** in the "
            "fit seconds; the fit seconds include the first, compiling step.\n\n" + _table(header, rows))


def _mitsuba(r: dict) -> str:
    mi = r.get("mitsuba") or []
    t1 = _table(["resolution", "spp", "seconds", "ns/sample"],
                [[f"{t['res']}²", t["spp"], t["seconds"], t["ns_per_sample"]] for t in mi])
    keys = [(s["res"], s["spp"]) for s in next(iter(r["models"].values()))["speedup_vs_mitsuba"]]
    header = ["model"] + [f"vs {spp} spp @ {res}²" for res, spp in keys]
    rows = [[name] + [f"{s['ratio']:,.0f}×" for s in m["speedup_vs_mitsuba"]] for name, m in r["models"].items()]
    spp = r["config"]["study_spp"]
    return (f"Mitsuba 3 ground truth of one light of the same scene (the study renders {spp[0]} spp for "
            f"training and {spp[1]} spp for scoring), median of repeats after a warm-up render.\n\n"
            + t1 + "\n\nSpeed-up of each trick's forward render (1 light) over that path tracing, "
            "at the same resolution:\n\n" + _table(header, rows))


def _memory(r: dict) -> str:
    rows = []
    for name, m in r["models"].items():
        mem = m.get("memory")
        if mem:
            rows.append([name, f"{mem['res']}²", mem["lights"], mem["steps"], mem["inputs_mib"],
                         mem["peak_mib"], mem["peak_mib"] - mem["inputs_mib"]])
    if not rows:
        return "(not measured)"
    return ("Peak resident memory (VmHWM) of a fresh process running Adam steps of a fit; "
            "\"inputs\" is the peak after importing and building the passes.\n\n"
            + _table(["model", "resolution", "lights", "steps", "inputs MiB", "peak MiB", "fit adds MiB"], rows))


def _truth(r: dict) -> str:
    t = r.get("truth")
    if not t:
        return "(not measured in this run)"
    rows = [[x["material"], f"{x['res']}²", x["spp"], x["rr_depth"], x["seconds"], x["seconds_per_million_samples"]]
            for x in t.get("throughput", [])]
    out = ("Uncached Mitsuba renders (`volpathmis`, the per-medium Russian-roulette depth) of one light "
           "on the default sphere.\n\n"
           + _table(["material", "resolution", "spp", "rr_depth", "seconds", "s per light per 10⁶ samples"], rows))
    cases = t.get("adaptive", [])
    if cases:
        rows = []
        for c in cases:
            a, f = c["adaptive"], c["fixed"]
            rows.append([c["scene"], f"{c['res']}²", f"{min(a['spp'])}–{max(a['spp'])}",
                         ", ".join(sorted(set(a["stopped"]))), a["truth_seconds"], f["truth_seconds"],
                         c["ratio"], c["half_width_adaptive"], c["half_width_fixed"],
                         "yes" if c["interval_equal_or_narrower"] else "no", a["chosen"]])
        out += ("\n\n`difftrans fit --model auto` (quick candidates, cross-validated) from an empty "
                "render cache: ground-truth seconds with adaptive references against every scored light "
                f"at {cases[0]['fixed_spp']} spp (training renders counted in both); the look score's "
                "interval half-width of the chosen model under each. Target: ratio ≥ 2 at an equal or "
                "narrower interval — " + ("**met**" if t.get("met") else "**missed**") + ".\n\n"
                + _table(["scene", "res", "adaptive spp", "stopped", "adaptive s", "fixed s", "ratio",
                          "half-width adaptive", "half-width fixed", "equal or narrower", "chosen"], rows))
    return out


def _targets(r: dict) -> str:
    rows = []
    for t in r.get("targets", []):
        what = {"forward_vs_glsl": f"forward ÷ GLSL at {t.get('res')}² ≤ 1",
                "value_and_grad_ratio": "value+grad ÷ forward ≤ 4",
                "fit_seconds": f"full fit ({t.get('optimizer')}) < 30 s"}[t["target"]]
        rows.append([t["model"], what, t["value"], "**met**" if t["met"] else "**missed**"])
    return _table(["model", "target", "value", ""], rows) if rows else "(none evaluated)"


def markdown(r: dict, *, json_path: str | None = None, notes: str = "", chart: str | None = None) -> str:
    """The BENCHMARKS.md text for a bench result."""
    cmd = r.get("command") or "difftrans bench --out out/bench.json --md BENCHMARKS.md"
    parts = [
        "# Benchmarks",
        "",
        "Generated by `difftrans bench` from " + (f"`{json_path}`" if json_path else "its JSON")
        + f" ({r['created']}; the whole run took {r.get('seconds', 0):.0f} s)"
        + (" — **`--quick`: tiny sizes, not meaningful speeds**." if r.get("quick") else ".")
        + " Regenerate everything below the notes with:",
        "",
        f"```\n{cmd}\n```",
        "",
        "Every time is the median of repeated runs after a warm-up, wall clock on this machine; "
        "compilation is measured separately and never included in a run time. Scene: "
        f"`{r['config']['scene']}`, each model at its physical initial guess; light maps "
        f"{r['config']['passes'].get('shadow_resolution')}², atlas {r['config']['passes'].get('uv_resolution')}² "
        "(the `difftrans fit` defaults). The fog model runs on the same (object) scene, over its empty "
        "backdrop, so that every model times the same pixels.",
        "",
        "## Machine",
        "",
        _machine(r),
        "",
    ]
    amend = r.get("amendments") or []
    if amend:
        parts += ["Rows added to this run later, on the same machine and configuration "
                  "(`difftrans bench --add-to`; their own timings, the rest unchanged):", ""]
        for a in amend:
            what = ([f"models {', '.join(a['models'])}"] if a.get("models") else []) + \
                   (["the ground-truth table"] if a.get("truth") else [])
            parts.append(f"* {a['created']}: {', '.join(what)} — `{a.get('command') or 'difftrans bench --add-to'}` "
                         f"({a.get('seconds', 0):.0f} s, load {a.get('load_average')} / {a.get('load_average_end')})")
        parts += [""]
    if notes.strip():
        parts += [notes.strip(), ""]
    parts += ["## Targets", "", _targets(r), "",
              "## Forward render per frame (ms, 1 light)", "",
              "JAX: `jit(model.render_lights)`; GLSL: the model's exported shader in the GL driver above "
              "on the same G-buffer, light maps and light (texture-space diffusion: its atlas passes too), "
              "`glFinish` and read-back included.", "", _forward(r), ""]
    if chart:
        parts += [f"![forward time against resolution]({chart})", ""]
    parts += ["## Scaling with pixels and lights", "", _scaling(r), "",
              "## Value and gradient", "", _vg(r), "",
              "## Fits to ground truth", "", _fit(r), "",
              "## Path tracing (Mitsuba) and speed-ups", "", _mitsuba(r), "",
              "## Ground truth: throughput and adaptive references", "", _truth(r), "",
              "## Memory", "", _memory(r), ""]
    return "\n".join(parts)


def plot_time_vs_resolution(r: dict, path: str) -> str:
    """A log-log chart of forward ms against pixels per model (JAX solid, GLSL dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.0), dpi=110)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, m) in enumerate(r["models"].items()):
        c = colors[i % len(colors)]
        pts = m["forward"]["by_resolution"]
        ax.plot([p["res"] for p in pts], [p["ms"] for p in pts], "o-", color=c, label=f"{name} (JAX)")
        gl = (m["glsl"] or {}).get("by_resolution", [])
        if gl:
            ax.plot([p["res"] for p in gl], [p["ms"] for p in gl], "s--", color=c, alpha=0.7,
                    label=f"{name} (GLSL)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    res = r["config"]["resolutions"]
    ax.set_xticks(res, [f"{s}²" for s in res])
    ax.set_xlabel("image size (pixels)")
    ax.set_ylabel("forward ms per frame (1 light)")
    ax.set_title("forward time against resolution" + (" (--quick)" if r.get("quick") else ""))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    from ..imageio import atomic_write

    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return path


#: the top-level fields of a bench result that the document reads
_REQUIRED = ("machine", "config", "models", "glsl_status", "created")


def load_result(path: str, field: str = "from_json") -> dict:
    """Read a ``difftrans bench`` JSON, checking that it is one.

    Raises:
        ValueError: naming ``field``: missing, a folder, unreadable, not JSON, not a bench
            result or lacking a field the document needs.
    """
    fix = "give the JSON that `difftrans bench --out` wrote"
    if not os.path.exists(path):
        raise FieldError(field, f"{path!r} does not exist; {fix}.")
    if os.path.isdir(path):
        raise FieldError(field, f"{path!r} is a folder; {fix}.")
    try:
        with open(path, encoding="utf-8") as f:
            r = json.load(f)
    except UnicodeDecodeError:
        raise FieldError(field, f"{path!r} is not a text (JSON) file; {fix}.") from None
    except json.JSONDecodeError as exc:
        raise FieldError(field, f"{path!r} is not valid JSON ({exc.msg}, line {exc.lineno}); "
                         f"{fix}.") from None
    except OSError as exc:
        raise FieldError(field, f"cannot read {path!r} ({exc.strerror or exc}).") from None
    from . import BENCH_FORMAT

    got = r.get("format") if isinstance(r, dict) else type(r).__name__
    if got != BENCH_FORMAT:
        raise FieldError(field, f"{path!r} is not a difftrans bench result (format {got!r}, "
                         f"expected {BENCH_FORMAT!r}); {fix}.")
    missing = [k for k in _REQUIRED if not isinstance(r.get(k), dict | str)]
    if missing:
        raise FieldError(field, f"{path!r} lacks {', '.join(missing)}: an incomplete or "
                         f"hand-edited result; {fix} (rerun the benchmark).")
    return r


def _chart_name() -> str:
    return CHART_FILE.replace(os.sep, "/")


def markdown_guard(md_path: str, *, overwrite: bool = False, field: str = "md"):
    """The output guard of BENCHMARKS.md at ``md_path`` and its chart beside it
    (:class:`difftrans.imageio.OutputFolder` over the document's folder, shared with the user's
    other files, command ``bench-md``): checks now, before anything is measured, that neither
    replaces a file difftrans did not write, unless ``overwrite``."""
    from ..imageio import OutputFolder, check_output_file

    full = check_output_file(md_path, field)
    guard = OutputFolder(os.path.dirname(full), "bench-md", overwrite=overwrite, field=field,
                         shared=True)
    guard.check_names([os.path.basename(full), _chart_name()])
    return guard


def json_guard(path: str, *, overwrite: bool = False, field: str = "out"):
    """The output guard of a bench result's JSON at ``path`` (command ``bench``; see
    :func:`markdown_guard`)."""
    from ..imageio import OutputFolder, check_output_file

    full = check_output_file(path, field)
    guard = OutputFolder(os.path.dirname(full), "bench", overwrite=overwrite, field=field,
                         shared=True)
    guard.check_names([os.path.basename(full)])
    return guard


def write_markdown(r: dict | str, md_path: str, *, json_path: str | None = None,
                   guard=None) -> dict:
    """Write BENCHMARKS.md (``md_path``) and its chart (``benchmarks/time_vs_resolution.png`` beside
    it) from a bench result or the path of its JSON (checked by :func:`load_result`). The
    document is generated before anything is written. ``guard``: the folder's guard
    (:func:`markdown_guard`; made here when None, refusing a user's file). Returns the paths
    written."""
    source = None
    if isinstance(r, str):
        source = r
        json_path = json_path or r
        r = load_result(r)
    root = os.path.dirname(os.path.abspath(md_path))
    notes_path = os.path.join(root, NOTES_FILE)
    notes = open(notes_path).read() if os.path.isfile(notes_path) else ""
    rel_json = os.path.relpath(json_path, root) if json_path else None
    try:
        text = markdown(r, json_path=rel_json, notes=notes, chart=CHART_FILE.replace(os.sep, "/"))
    except (KeyError, TypeError, IndexError, AttributeError, StopIteration) as exc:
        if source is None:  # a result built in this process: a bug, not an input problem
            raise
        raise FieldError("from_json", f"{source!r} is missing or has a malformed field ({exc!r}): an "
                         "incomplete or hand-edited result; rerun the benchmark.") from None
    from ..imageio import atomic_write

    guard = guard if guard is not None else markdown_guard(md_path)
    names = guard.begin([os.path.basename(md_path), _chart_name()])
    chart = plot_time_vs_resolution(r, guard.path(names[1]))
    atomic_write(guard.path(names[0]), lambda tmp: _write_text(tmp, text))
    guard.commit(names)
    return {"markdown": md_path, "chart": chart}


def _write_text(path: str, text: str) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
