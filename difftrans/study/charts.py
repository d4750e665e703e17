"""The study's charts (matplotlib, Agg): one PNG per question, axes labelled with units.

Every chart is written even when its experiment has no rows (it then says so), so a quick sweep
and a full sweep produce the same files.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["make_charts", "CHARTS", "pareto_front", "equal_error_spp"]

CHARTS = ("claim_look_score.png", "speed_accuracy.png", "thickness_error.png",
          "shadowmap_resolution.png", "fog_encoding.png", "tsd_uv.png", "light_direction.png",
          "gt_noise.png", "restarts.png", "model_selection.png")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    from .. import imageio

    fig.tight_layout()
    imageio.atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    _plt().close(fig)
    return path


def _empty(path, title):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.text(0.5, 0.5, f"{title}\n(no rows in this sweep)", ha="center", va="center")
    ax.set_axis_off()
    return _save(fig, path)


def _rows(table, experiment):
    if table is None or table.empty or "experiment" not in table:
        return table.iloc[0:0] if table is not None else None
    return table[table["experiment"] == experiment]


def _chart(experiment: str, title: str):
    """Decorator: call ``fn(rows, plt, path)`` with the experiment's rows, or write the "no rows"
    placeholder chart when the sweep has none."""
    def wrap(fn):
        def run(table, path):
            d = _rows(table, experiment)
            if d is None or d.empty:
                return _empty(path, title)
            return fn(d, _plt(), path)
        run.__name__ = fn.__name__
        run.__doc__ = fn.__doc__
        return run
    return wrap


def pareto_front(x, y) -> np.ndarray:
    """Indices of the points not dominated in (lower x, lower y), sorted by x."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    order = np.argsort(x)
    front, best = [], np.inf
    for i in order:
        if y[i] < best:
            front.append(i)
            best = y[i]
    return np.asarray(front, int)


def equal_error_spp(model_error: float, spp, errors) -> float:
    """The (log-interpolated) Mitsuba spp whose error equals ``model_error``; nan when the error
    lies outside the range Mitsuba's measured spp cover (the reports then print a bound)."""
    spp, errors = np.asarray(spp, float), np.asarray(errors, float)
    order = np.argsort(spp)
    spp, errors = spp[order], errors[order]
    for i in range(len(spp) - 1):
        e0, e1 = errors[i], errors[i + 1]
        if (e0 - model_error) * (e1 - model_error) <= 0 and e0 != e1:
            t = (e0 - model_error) / (e0 - e1)
            return float(np.exp(np.log(spp[i]) + t * (np.log(spp[i + 1]) - np.log(spp[i]))))
    return float("nan")


@_chart("claim", "look score per model")
def claim_chart(d, plt, path):
    d = d[d["model"] != "auto"]
    models = list(dict.fromkeys(d["model"]))
    fig, ax = plt.subplots(figsize=(max(6, 0.7 * len(models) + 2), 4))
    for i, m in enumerate(models):
        v = d[d["model"] == m]["look_score"].astype(float).values
        ax.scatter(np.full(len(v), i) + np.linspace(-0.2, 0.2, len(v)) if len(v) > 1 else [i], v, s=12,
                   alpha=0.7)
        if len(v):
            ax.hlines(np.median(v), i - 0.3, i + 0.3, color="k")
    ax.axhline(0.9, color="r", ls="--", label="90 % of the look")
    ax.set_xticks(range(len(models)))
    ax.set_xticklabels(models, rotation=45, ha="right")
    ax.set_ylabel("held-out look score 1 − ΔE00/ΔE00(Lambert)")
    ax.set_title("Share of the translucency look recovered (each dot: a scene × material)")
    ax.legend(loc="lower right")
    return _save(fig, path)


def speed_chart(table, path):
    c = _rows(table, "claim")
    s = _rows(table, "speed")
    if (c is None or c.empty) and (s is None or s.empty):
        return _empty(path, "speed vs accuracy")
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    pts = []
    if s is not None and not s.empty:
        scene, mat = s["scene"].iloc[0], s["material"].iloc[0]
        ax.plot(s["forward_ms"], s["delta_e00"], "k-o", label="Mitsuba volpathmis (spp labelled)")
        for _, r in s.iterrows():
            ax.annotate(f"{int(r['spp'])}", (r["forward_ms"], r["delta_e00"]), fontsize=7,
                        textcoords="offset points", xytext=(3, 3))
            pts.append((r["forward_ms"], r["delta_e00"], r["model"]))
        c = c[(c["scene"] == scene) & (c["material"] == mat)] if c is not None else c
    if c is not None and not c.empty:
        c = c[c["model"] != "auto"]
        ax.scatter(c["forward_ms"], c["delta_e00"], c="tab:blue", s=25, zorder=3, label="tricks (fitted)")
        for _, r in c.iterrows():
            ax.annotate(r["model"], (r["forward_ms"], r["delta_e00"]), fontsize=7,
                        textcoords="offset points", xytext=(3, -8))
            pts.append((r["forward_ms"], r["delta_e00"], r["model"]))
    if pts:
        x = np.array([p[0] for p in pts])
        y = np.array([p[1] for p in pts])
        f = pareto_front(x, y)
        ax.step(x[f], y[f], where="post", color="tab:red", alpha=0.6, label="Pareto frontier")
    ax.set_xscale("log")
    ax.set_xlabel("time per frame, one light (ms, log scale; this machine)")
    ax.set_ylabel("held-out error (mean ΔE00 vs reference)")
    ax.set_title("Speed vs accuracy")
    ax.legend(fontsize=8)
    return _save(fig, path)


@_chart("thickness", "depth-map thickness error")
def thickness_chart(d, plt, path):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    g = d.groupby(["scene", "shadow_res"], as_index=False)[["sampling_error_mm", "technique_error_mm",
                                                           "total_error_mm"]].mean()
    for scene, sub in g.groupby("scene"):
        axes[0].plot(sub["shadow_res"], sub["sampling_error_mm"], "-o", label=scene)
        axes[1].plot(sub["shadow_res"], sub["total_error_mm"], "-o", label=scene)
    axes[0].set_title("sampling error: map vs ray-cast entry")
    axes[1].set_title("total error: map vs true in-medium length")
    for ax in axes:
        ax.set_xscale("log", base=2)
        ax.set_xlabel("shadow-map resolution (texels per side)")
        ax.set_ylabel("mean |Δ thickness| (mm)")
        ax.legend(fontsize=8)
    return _save(fig, path)


@_chart("shadowmap", "depth-map model vs shadow-map resolution and bias")
def shadowmap_chart(d, plt, path):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    mp = d[d.get("thickness", "map") == "map"] if "thickness" in d else d
    for scene, sub in mp.groupby("scene"):
        bias0 = sub["bias"].mode().iloc[0] if len(sub) else 0.1
        r = sub[sub["bias"] == bias0].sort_values("shadow_res")
        axes[0].plot(r["shadow_res"], r["delta_e00"], "-o", label=f"{scene} (bias {bias0} mm)")
        res0 = sub["shadow_res"].mode().iloc[0]
        b = sub[sub["shadow_res"] == res0].sort_values("bias")
        axes[1].plot(b["bias"], b["delta_e00"], "-o", label=f"{scene} ({res0}²)")
    if "thickness" in d:
        for scene, sub in d[d["thickness"] != "map"].groupby("scene"):
            for _, r in sub.iterrows():
                axes[0].axhline(r["delta_e00"], ls=":", alpha=0.6, label=f"{scene}: {r['thickness']} thickness")
    axes[0].set_xscale("log", base=2)
    axes[0].set_xlabel("shadow-map resolution (texels per side)")
    axes[1].set_xlabel("depth bias (mm)")
    for ax in axes:
        ax.set_ylabel("held-out ΔE00 of the fitted depth-map model")
        ax.legend(fontsize=7)
    return _save(fig, path)


@_chart("fog_encoding", "RGB8-encoded depth")
def fog_chart(d, plt, path):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for dither, sub in d.groupby("dither"):
        sub = sub.sort_values("bits")
        lab = "dithered" if dither else "no dithering"
        axes[0].semilogy(sub["bits"], sub["thickness_rmse_mm"], "-o", label=lab)
        axes[1].plot(sub["bits"], sub["delta_e00"], "-o", label=lab)
    axes[0].set_ylabel("thickness RMSE vs float (mm)")
    axes[1].set_ylabel("fog image ΔE00 vs float thickness")
    for ax in axes:
        ax.set_xlabel(f"depth bits in RGB8 (frustum {d['near_mm'].iloc[0]:g}–{d['far_mm'].iloc[0]:g} mm)")
        ax.legend(fontsize=8)
    return _save(fig, path)


@_chart("tsd_uv", "texture-space diffusion at seams and stretch")
def tsd_chart(d, plt, path):
    labels = [f"{r.scene}/{r.uv}\n{r.edge}, {'stretch' if r.stretch else 'no stretch'}" for r in d.itertuples()]
    x = np.arange(len(d))
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(d) + 2), 4))
    ax.bar(x - 0.2, d["delta_e00_rest"], 0.4, label="pixels away from seams")
    ax.bar(x + 0.2, d["delta_e00_seam"].fillna(0), 0.4, label="pixels next to UV seams")
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=7, rotation=30, ha="right")
    ax.set_ylabel("held-out ΔE00")
    ax.set_title("Texture-space diffusion: seams, stretch correction, gutter handling")
    ax.legend(fontsize=8)
    return _save(fig, path)


@_chart("light_direction", "light direction sweep")
def direction_chart(d, plt, path):
    dirs = ["front", "side", "grazing", "back"]
    fig, ax = plt.subplots(figsize=(7, 4))
    for model, sub in d.groupby("model", sort=False):
        sub = sub.set_index("direction").reindex(dirs)
        ax.plot(dirs, sub["delta_e00"], "-o", label=model)
    ax.set_xlabel("light direction relative to the viewer")
    ax.set_ylabel("ΔE00 on that light (trained on the ring)")
    ax.legend(fontsize=8)
    return _save(fig, path)


@_chart("gt_noise", "ground-truth noise")
def noise_chart(d, plt, path):
    fig, ax = plt.subplots(figsize=(6, 4))
    for model, sub in d.groupby("model", sort=False):
        sub = sub.sort_values("train_spp")
        ax.plot(sub["train_spp"], sub["delta_e00"], "-o", label=model)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("samples per pixel of the training ground truth")
    ax.set_ylabel("held-out ΔE00 (vs the high-spp reference)")
    ax.legend(fontsize=8)
    return _save(fig, path)


@_chart("restarts", "fit stability (restarts)")
def restarts_chart(d, plt, path):
    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.arange(len(d))
    lo = d["delta_e00"] - d["delta_e00_min"]
    hi = d["delta_e00_max"] - d["delta_e00"]
    ax.errorbar(x, d["delta_e00"], yerr=[np.maximum(lo, 0), np.maximum(hi, 0)], fmt="o", capsize=5)
    ax.set_xticks(x)
    ax.set_xticklabels(d["model"])
    ax.set_ylabel("held-out ΔE00: best start and the range over random starts")
    return _save(fig, path)


@_chart("claim", "model selection")
def selection_chart(d, plt, path):
    autos = d[d["model"] == "auto"]
    counts = autos["auto_choice"].value_counts()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].bar(counts.index.astype(str), counts.values)
    axes[0].set_ylabel("scene × material cases")
    axes[0].set_title("model chosen by --model auto")
    axes[0].tick_params(axis="x", rotation=45)
    first = d[(d["scene"] == d["scene"].iloc[0]) & (d["material"] == d["material"].iloc[0]) & (d["model"] != "auto")]
    axes[1].scatter(first["n_params"], first["delta_e00"])
    for _, r in first.iterrows():
        axes[1].annotate(r["model"], (r["n_params"], r["delta_e00"]), fontsize=7)
    axes[1].set_xlabel("parameters")
    axes[1].set_ylabel("held-out ΔE00")
    axes[1].set_title(f"frontier: {d['scene'].iloc[0]} / {d['material'].iloc[0]}")
    return _save(fig, path)


def make_charts(table, folder: str) -> list[str]:
    os.makedirs(folder, exist_ok=True)
    fns = (claim_chart, speed_chart, thickness_chart, shadowmap_chart, fog_chart, tsd_chart,
           direction_chart, noise_chart, restarts_chart, selection_chart)
    return [fn(table, os.path.join(folder, name)) for fn, name in zip(fns, CHARTS, strict=True)]
