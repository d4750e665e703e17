"""The study's charts (matplotlib, Agg): one PNG per question, axes labelled with units, drawn
from the results table only.

Every chart is written even when its experiment has no rows (it then says so), so a quick sweep
and a full sweep produce the same files.
"""

from __future__ import annotations

import os

import numpy as np

from .report import claim_summary, cost_table, pareto_front

__all__ = ["make_charts", "CHARTS"]

#: the folder of the charts, inside the study's output folder
CHARTS_DIR = "charts"
CHARTS = ("claim_look.png", "family_look.png", "oracle_gap.png", "speed_accuracy.png",
          "direction_look.png", "sensitivity.png", "thickness_error.png", "shadowmap.png",
          "tsd_uv.png", "restarts.png", "fog_encoding.png", "model_selection.png", "study_cost.png")
_DIRS = ("front", "side", "grazing", "back")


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
    """Decorator: call ``fn(rows, plt, path, table)`` with the experiment's rows, or write the
    "no rows" placeholder chart when the sweep has none."""
    def wrap(fn):
        def run(table, path):
            d = _rows(table, experiment)
            if d is None or d.empty:
                return _empty(path, title)
            return fn(d, _plt(), path, table)
        run.__name__ = fn.__name__
        run.__doc__ = fn.__doc__
        return run
    return wrap


@_chart("claim", "best look per case")
def claim_chart(d, plt, path, table):
    """Per case: the best trick's look with its interval, the ceiling, the input ceiling."""
    s = claim_summary(table)
    if not s:
        return _empty(path, "best look per case")
    fig, ax = plt.subplots(figsize=(max(7, 0.35 * len(s) + 3), 4.5))
    x = np.arange(len(s))
    look = np.array([r["look"] for r in s])
    err = np.array([[r["look"] - r["look_lo"] for r in s], [r["look_hi"] - r["look"] for r in s]])
    ax.errorbar(x, look, yerr=np.maximum(err, 0), fmt="o", capsize=3, label="best trick (90 % CI)")
    ax.scatter(x, [r["ceiling"] for r in s], marker="_", s=200, c="0.4", label="ceiling (perfect model)")
    ax.scatter(x, [r["input_ceiling"] for r in s], marker="^", c="tab:green", s=25,
               label="input ceiling (regressor)")
    ax.axhline(0.9, color="tab:red", ls="--", label="90 % of the look")
    ax.set_xticks(x)
    ax.set_xticklabels([r["case"] for r in s], rotation=75, ha="right", fontsize=7)
    ax.set_ylabel("debiased look 1 − E/E(Lambert), held-out lights")
    ax.set_ylim(min(-0.1, float(np.nanmin(look)) - 0.1), 1.05)
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title("Best fitted trick per case")
    return _save(fig, path)


@_chart("claim", "look per candidate")
def family_chart(d, plt, path, table):
    d = d[d["role"].isin(["candidate"])]
    models = list(dict.fromkeys(d["model"]))
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(models) + 2), 4))
    for i, m in enumerate(models):
        v = d[d["model"] == m]["look"].astype(float).values
        ax.scatter(i + np.linspace(-0.2, 0.2, len(v)) if len(v) > 1 else [i], np.clip(v, -1, None), s=10,
                   alpha=0.7)
        if len(v):
            ax.hlines(np.nanmedian(v), i - 0.3, i + 0.3, color="k")
    ax.axhline(0.9, color="r", ls="--", label="90 % of the look")
    ax.set_xticks(range(len(models)))
    ax.set_xticklabels(models, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("debiased look (held-out; clipped at −1)")
    ax.set_title("Each dot: one case (bar: median)")
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


@_chart("oracle", "oracle vs cross-validated look")
def oracle_chart(d, plt, path, table):
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for fam, sub in d.groupby("family", sort=False):
        ax.scatter(np.clip(sub["cv_look"], -1, 1), np.clip(sub["look"], -1, 1), s=14, label=fam)
    ax.plot([-1, 1], [-1, 1], "k:", lw=1)
    ax.axhline(0.9, color="r", ls="--", lw=0.8)
    ax.axvline(0.9, color="r", ls="--", lw=0.8)
    ax.set_xlabel("cross-validated look (one parameter set for every light)")
    ax.set_ylabel("oracle look (fitted on each scored light)")
    ax.legend(fontsize=6, ncol=2)
    return _save(fig, path)


def speed_chart(table, path):
    """Per case (up to 12): tricks (JAX ms at the cost resolution vs debiased error), the Pareto
    frontier, and Mitsuba's spp sweep on the same axes."""
    c = _rows(table, "claim")
    m = _rows(table, "mitsuba")
    if c is None or c.empty:
        return _empty(path, "speed vs accuracy")
    cost = cost_table(table)
    cases = list(dict.fromkeys(c["case"]))[:12]
    n = len(cases)
    cols = min(4, n)
    rows = -(-n // cols)
    plt = _plt()
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.3 * rows), squeeze=False)
    for ax, case in zip(axes.flat, cases, strict=False):
        t = c[(c["case"] == case) & c["role"].isin(["candidate", "baseline"])]
        scene = t["scene"].iloc[0]
        ms = np.array([cost.get((scene, x), {}).get("jax_ms", np.nan) for x in t["model"]])
        ok = np.isfinite(ms)
        ax.scatter(ms[ok], t["de"].values[ok], s=14, c="tab:blue", label="tricks (JAX)")
        if ok.any():
            f = pareto_front(ms[ok], t["de"].values[ok])
            ax.step(ms[ok][f], t["de"].values[ok][f], where="post", c="tab:red", alpha=0.6,
                    label="frontier")
            for i in f:
                ax.annotate(t["model"].values[ok][i], (ms[ok][i], t["de"].values[ok][i]), fontsize=6)
        if m is not None and not m.empty:
            mm = m[m["case"] == case].sort_values("spp")
            ax.plot(mm["ms_frame"], mm["de"], "k-o", ms=3, label="Mitsuba (spp sweep)")
        ax.set_xscale("log")
        ax.set_title(case, fontsize=8)
        ax.set_xlabel("ms per frame (log)", fontsize=7)
        ax.set_ylabel("debiased ΔE*ab", fontsize=7)
        ax.tick_params(labelsize=6)
    for ax in list(axes.flat)[n:]:
        ax.set_axis_off()
    axes.flat[0].legend(fontsize=6)
    return _save(fig, path)


@_chart("claim", "look per light direction")
def direction_chart(d, plt, path, table):
    import warnings

    d = d[d["role"] == "candidate"]
    fig, ax = plt.subplots(figsize=(7, 4))
    for fam, sub in d.groupby("family", sort=False):
        with warnings.catch_warnings():  # a direction class no light of the cases fell in
            warnings.simplefilter("ignore", RuntimeWarning)
            med = [np.nanmedian(sub[f"look_{k}"].astype(float)) if f"look_{k}" in sub else np.nan
                   for k in _DIRS]
        ax.plot(_DIRS, med, "-o", label=fam)
    ax.axhline(0.9, color="r", ls="--", lw=0.8)
    ax.set_xlabel("light direction relative to the viewer (direction class)")
    ax.set_ylabel("median look over the cases")
    ax.legend(fontsize=6, ncol=2)
    return _save(fig, path)


@_chart("sensitivity", "training spp and fit resolution")
def sensitivity_chart(d, plt, path, table):
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for (mat, model, fr), sub in d.groupby(["material", "model", "fit_res"], sort=False):
        sub = sub.sort_values("train_spp")
        ax.errorbar(sub["train_spp"], sub["look"], yerr=[sub["look"] - sub["look_lo"], sub["look_hi"] - sub["look"]],
                    fmt="-o", capsize=3, label=f"{mat} / {model} / fit {fr} px")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("training ground truth spp")
    ax.set_ylabel("held-out look (same references)")
    ax.legend(fontsize=6)
    return _save(fig, path)


@_chart("thickness", "depth-map thickness error")
def thickness_chart(d, plt, path, table):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    g = d.groupby(["scene", "shadow_res"], as_index=False)[["sampling_error_mm", "total_error_mm"]].mean()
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


@_chart("shadowmap", "shadow-map resolution and bias")
def shadowmap_chart(d, plt, path, table):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    mp = d[d["thickness"] == "map"]
    for scene, sub in mp.groupby("scene"):
        b0 = sub["bias"].mode().iloc[0]
        r = sub[sub["bias"] == b0].sort_values("shadow_res")
        axes[0].plot(r["shadow_res"], r["look"], "-o", label=f"{scene} (bias {b0} mm)")
        r0 = sub["shadow_res"].max()
        b = sub[sub["shadow_res"] == r0].sort_values("bias")
        axes[1].plot(b["bias"], b["look"], "-o", label=f"{scene} ({r0:.0f}²)")
    for scene, sub in d[d["thickness"] != "map"].groupby("scene"):
        for _, r in sub.iterrows():
            axes[0].axhline(r["look"], ls=":", alpha=0.6, label=f"{scene}: {r['thickness']} thickness")
    axes[0].set_xscale("log", base=2)
    axes[0].set_xlabel("shadow-map resolution (texels per side)")
    axes[1].set_xlabel("depth bias (mm)")
    for ax in axes:
        ax.set_ylabel("held-out look of the fitted probe")
        ax.legend(fontsize=6)
    return _save(fig, path)


@_chart("tsd_uv", "texture-space diffusion at seams and stretch")
def tsd_chart(d, plt, path, table):
    labels = [f"{r.scene}/{r.uv}\n{r.edge}, {'stretch' if r.stretch else 'no stretch'}, {r.uv_res}²"
              for r in d.itertuples()]
    x = np.arange(len(d))
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(d) + 2), 4))
    ax.bar(x - 0.2, d["de00_rest"], 0.4, label="pixels away from seams")
    ax.bar(x + 0.2, d["de00_seam"].fillna(0), 0.4, label="pixels next to UV seams")
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=6, rotation=30, ha="right")
    ax.set_ylabel("held-out plain ΔE00")
    ax.legend(fontsize=8)
    return _save(fig, path)


@_chart("restarts", "fit stability (restarts)")
def restarts_chart(d, plt, path, table):
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(d) + 2), 4))
    x = np.arange(len(d))
    lo = d["de00"] - d["de00_min"]
    hi = d["de00_max"] - d["de00"]
    ax.errorbar(x, d["de00"], yerr=[np.maximum(lo, 0), np.maximum(hi, 0)], fmt="o", capsize=5)
    ax.set_xticks(x)
    ax.set_xticklabels(d["family"], rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("held-out ΔE00: physical start and the range over random starts")
    return _save(fig, path)


@_chart("fog_encoding", "RGB8-encoded depth")
def fog_chart(d, plt, path, table):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for dither, sub in d.groupby("dither"):
        sub = sub.sort_values("bits")
        lab = "dithered" if dither else "no dithering"
        axes[0].semilogy(sub["bits"], sub["thickness_rmse_mm"], "-o", label=lab)
        axes[1].plot(sub["bits"], sub["de00"], "-o", label=lab)
    axes[0].set_ylabel("thickness RMSE vs float (mm)")
    axes[1].set_ylabel("fog image ΔE00 vs float thickness")
    for ax in axes:
        ax.set_xlabel("depth bits in RGB8")
        ax.legend(fontsize=8)
    return _save(fig, path)


@_chart("claim", "model selection")
def selection_chart(d, plt, path, table):
    autos = d[d["role"] == "auto"]
    counts = autos["auto_choice"].value_counts()
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.bar(counts.index.astype(str), counts.values)
    ax.set_ylabel("cases")
    ax.set_title("model chosen by --model auto (paired selection)")
    ax.tick_params(axis="x", rotation=45)
    return _save(fig, path)


@_chart("case", "study cost")
def cost_chart(d, plt, path, table):
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(d) + 2), 4))
    x = np.arange(len(d))
    bottom = np.zeros(len(d))
    for col, lab in (("truth_seconds", "ground truth (Mitsuba)"), ("fit_seconds", "fits (folds)"),
                     ("oracle_seconds", "oracle fits"), ("ceiling_seconds", "input ceiling")):
        v = d[col].astype(float).fillna(0).values
        ax.bar(x, v, bottom=bottom, label=lab)
        bottom += v
    ax.set_xticks(x)
    ax.set_xticklabels(d["case"], rotation=75, ha="right", fontsize=7)
    ax.set_ylabel("seconds (this machine)")
    ax.legend(fontsize=7)
    return _save(fig, path)


def make_charts(table, folder: str) -> list[str]:
    os.makedirs(folder, exist_ok=True)
    fns = (claim_chart, family_chart, oracle_chart, speed_chart, direction_chart, sensitivity_chart,
           thickness_chart, shadowmap_chart, tsd_chart, restarts_chart, fog_chart, selection_chart,
           cost_chart)
    return [fn(table, os.path.join(folder, name)) for fn, name in zip(fns, CHARTS, strict=True)]
