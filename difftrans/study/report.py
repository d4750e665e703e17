"""The study's table (CSV, Parquet, JSON) and RESULTS.md, written from the measured rows.

Every sentence of RESULTS.md that states a result is generated from the numbers in the table; the
conclusion says plainly whether the tricks reach 90 % of the look and where they do not.
"""

from __future__ import annotations

import os
import platform
from datetime import date

import numpy as np

from .charts import equal_error_spp

__all__ = ["write_table", "write_results_md", "claim_summary"]


def write_table(rows: list[dict], out: str):
    """All rows as a DataFrame, written to results.csv / results.parquet / results.json."""
    import pandas as pd

    from .. import imageio

    table = pd.DataFrame(rows)
    if not table.empty:
        table = table.sort_values(["experiment"], kind="stable").reset_index(drop=True)
    imageio.atomic_write(os.path.join(out, "results.csv"), lambda tmp: table.to_csv(tmp, index=False))
    imageio.atomic_write(os.path.join(out, "results.parquet"),
                         lambda tmp: table.to_parquet(tmp, index=False))
    imageio.atomic_write(os.path.join(out, "results.json"),
                         lambda tmp: table.to_json(tmp, orient="records", indent=1))
    return table


def _f(x, nd=2):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    return "–" if not np.isfinite(x) else f"{x:.{nd}f}"


def claim_summary(table):
    """Per scene × material: the best trick (lowest held-out ΔE00, Lambert and auto excluded)."""
    c = table[(table["experiment"] == "claim")] if "experiment" in table else table.iloc[0:0]
    out = []
    for (scene, mat), sub in c.groupby(["scene", "material"], sort=False):
        tricks = sub[~sub["model"].isin(["auto", "lambert", "no fog (backdrop)"])]
        if tricks.empty:
            continue
        best = tricks.loc[tricks["delta_e00"].astype(float).idxmin()]
        auto = sub[sub["model"] == "auto"]
        out.append({"scene": scene, "material": mat, "best": best["model"],
                    "look": float(best["look_score"]), "jnd": float(best["jnd_share"]),
                    "flip": float(best["flip"]), "de": float(best["delta_e00"]),
                    "lambert_de": float(best["lambert_delta_e00"]), "floor": float(best["floor_delta_e00"]),
                    "floor_flag": bool(best["floor_flag"]), "reaches": bool(best["look_score"] >= 0.9),
                    "auto": auto["auto_choice"].iloc[0] if len(auto) else ""})
    return out


def _conclusion(table, summary) -> str:
    if not summary:
        return "No claim rows were computed in this sweep."
    obj = [s for s in summary if s["scene"] != "fog_volume"]
    n = len(obj)
    reach = [s for s in obj if s["reaches"]]
    looks = np.array([s["look"] for s in obj]) if obj else np.array([np.nan])
    flagged = sum(s["floor_flag"] for s in summary)
    models = {}
    for s in obj:
        models[s["best"]] = models.get(s["best"], 0) + 1
    top = sorted(models.items(), key=lambda kv: -kv[1])
    c = table[(table["experiment"] == "claim") & (table["scene"] != "fog_volume")]
    per_model = c[~c["model"].isin(["auto", "lambert"])].groupby("model")["look_score"].median()
    best_model = per_model.idxmax() if len(per_model) else "–"
    parts = [
        f"Across {n} object scene × material cases, the best fitted trick reached 90 % of the look "
        f"(look score ≥ 0.9 on held-out lights) in {len(reach)} case{'s' if len(reach) != 1 else ''} "
        f"({100.0 * len(reach) / max(n, 1):.0f} %); the median best look score was {np.nanmedian(looks):.2f} "
        f"(range {np.nanmin(looks):.2f} – {np.nanmax(looks):.2f}).",
        f"The trick that was most often best: {top[0][0]} ({top[0][1]} of {n} cases)." if top else "",
        f"By median look score over the object cases, the strongest single model was {best_model} "
        f"({per_model.max():.2f})." if len(per_model) else "",
    ]
    if reach:
        parts.append("The claim holds for: " + ", ".join(f"{s['scene']}/{s['material']}" for s in reach[:12])
                     + (" …" if len(reach) > 12 else "") + ".")
    miss = [s for s in obj if not s["reaches"]]
    if miss:
        worst = sorted(miss, key=lambda s: s["look"])[:4]
        parts.append("It fails most clearly for: " + ", ".join(
            f"{s['scene']}/{s['material']} (best {s['best']}, look {s['look']:.2f})" for s in worst) + ".")
    if flagged:
        parts.append(f"{flagged} case(s) have a ground-truth noise floor above a quarter of the "
                     "Lambert error; their scores are noise-limited (see the floor column).")
    parts.append("Look scores measure ΔE00 only; the JND share and FLIP columns show how much of the "
                 "remaining error is visible.")
    return " ".join(p for p in parts if p)


def _speed_lines(table) -> list[str]:
    s = table[table["experiment"] == "speed"]
    c = table[table["experiment"] == "claim"]
    if s.empty or c.empty:
        return ["(no speed rows in this sweep)"]
    scene, mat = s["scene"].iloc[0], s["material"].iloc[0]
    c = c[(c["scene"] == scene) & (c["material"] == mat) & (c["model"] != "auto")]
    lines = [f"Scene {scene} / {mat}. Mitsuba rows: time per frame of a {s['spp'].max():.0f}-spp-or-less render "
             "and its error against the scoring reference.", "",
             "| method | ms / frame | held-out ΔE00 | equal-error Mitsuba spp | Mitsuba ms at that spp | speed-up |",
             "|---|---|---|---|---|---|"]
    for _, r in s.sort_values("spp").iterrows():
        lines.append(f"| Mitsuba {int(r['spp'])} spp | {_f(r['forward_ms'], 1)} | {_f(r['delta_e00'])} | | | |")
    for _, r in c.sort_values("forward_ms").iterrows():
        eq = equal_error_spp(float(r["delta_e00"]), s["spp"], s["delta_e00"])
        if np.isfinite(eq):
            ms_eq = float(np.exp(np.interp(np.log(eq), np.log(s["spp"].astype(float)),
                                           np.log(s["forward_ms"].astype(float)))))
            speed = ms_eq / float(r["forward_ms"])
            eq_s = _f(eq, 1)
        else:
            ms_eq, speed = float("nan"), float("nan")
            lo, hi = s["spp"].min(), s["spp"].max()
            worse = float(r["delta_e00"]) > float(s["delta_e00"].max())
            eq_s = f"< {lo:.0f} (worse than Mitsuba at {lo:.0f} spp)" if worse else f"> {hi:.0f}"
        lines.append(f"| {r['model']} | {_f(r['forward_ms'], 3)} | {_f(r['delta_e00'])} | {eq_s} | "
                     f"{_f(ms_eq, 1)} | {_f(speed, 0)}× |")
    return lines


def _table_md(df, cols, fmt=None) -> list[str]:
    if df is None or df.empty:
        return ["(no rows in this sweep)"]
    fmt = fmt or {}
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    def cell(v, c):
        if isinstance(v, str):
            return v
        if isinstance(v, bool | np.bool_):
            return "yes" if v else "no"
        return _f(v, fmt.get(c, 2))

    for _, r in df.iterrows():
        lines.append("| " + " | ".join(cell(r[c], c) for c in cols) + " |")
    return lines


def _scope_lines(table) -> list[str]:
    """Which scene × material cases the claim table holds, read from the rows themselves."""
    if table.empty or "experiment" not in table:
        return ["Scope: no rows."]
    c = table[table["experiment"] == "claim"]
    per = {}
    for scene, mat in c[["scene", "material"]].drop_duplicates().itertuples(index=False):
        per.setdefault(scene, []).append(mat or "(its own medium)")
    cases = "; ".join(f"{s}: {', '.join(ms)}" for s, ms in per.items())
    kinds = table["experiment"].value_counts()
    return [f"Scope of the claim table ({sum(len(v) for v in per.values())} scene × material cases): "
            f"{cases}. Rows per experiment: " + ", ".join(f"{k} {v}" for k, v in kinds.items()) + "."]


def write_results_md(table, out: str, cfg, chart_files: list[str], failed: list) -> str:
    from .. import imageio

    summary = claim_summary(table) if not table.empty else []
    rel = lambda p: os.path.relpath(p, out)  # noqa: E731
    charts = {os.path.basename(p): rel(p) for p in chart_files}
    L = [
        "# Does a cheap trick give 90 % of the look of a full BSSRDF?", "",
        f"Generated by `difftrans study{' --quick' if cfg.quick else ''} --out {out}` on {date.today()} "
        f"({platform.machine()}, {os.cpu_count()} CPU cores). Images {cfg.res[0]}×{cfg.res[1]}, training "
        f"ground truth {cfg.spp} spp, scoring reference {cfg.score_spp} spp (two halves: their difference "
        f"is the noise floor), {cfg.steps} optimiser steps. Every number below is read from "
        "`results.csv` in this folder.", "",
        *_scope_lines(table), "",
        "## Conclusion", "", _conclusion(table, summary), "",
        "## 1. The claim table", "",
        "Best trick per scene × material (held-out lights). look = 1 − ΔE00(trick)/ΔE00(best-fit "
        "Lambert); JND = share of pixels with ΔE00 < 2.3; floor = ΔE00 between the two reference halves.", "",
        "| scene | material | best trick | look | JND share | FLIP | ΔE00 | Lambert ΔE00 | floor | reaches 90 % | auto chose |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        L.append(f"| {s['scene']} | {s['material']} | {s['best']} | {_f(s['look'])} | {_f(s['jnd'])} | "
                 f"{_f(s['flip'], 3)} | {_f(s['de'])} | {_f(s['lambert_de'])} | {_f(s['floor'])}"
                 f"{' ⚠' if s['floor_flag'] else ''} | {'yes' if s['reaches'] else 'no'} | {s['auto']} |")
    c = table[table["experiment"] == "claim"] if not table.empty else table
    if not c.empty:
        agg = c[c["model"] != "auto"].groupby("model", sort=False).agg(
            look_median=("look_score", "median"), reaches=("reaches_90", "mean"),
            jnd=("jnd_share", "median"), flip=("flip", "median"), de=("delta_e00", "median"),
            ms=("forward_ms", "median"), params=("n_params", "median")).reset_index()
        L += ["", "Per model over all cases (medians; `reaches` = share of cases with look ≥ 0.9):", ""]
        L += _table_md(agg, ["model", "look_median", "reaches", "jnd", "flip", "de", "ms", "params"],
                       {"flip": 3, "ms": 3, "params": 0})
    L += ["", f"![look score per model]({charts.get('claim_look_score.png', '')})", "",
          "## 2. Speed vs accuracy", "", *_speed_lines(table), "",
          f"![speed vs accuracy]({charts.get('speed_accuracy.png', '')})", "",
          "## 3. Stability where methods fail", "",
          "### Depth-map thickness: concavity and holes", ""]
    t = table[table["experiment"] == "thickness"] if not table.empty else table
    if not t.empty:
        g = t.groupby(["scene", "shadow_res"], as_index=False)[["sampling_error_mm", "technique_error_mm",
                                                               "total_error_mm", "share_wrong_1mm"]].mean()
        L += _table_md(g, ["scene", "shadow_res", "sampling_error_mm", "technique_error_mm",
                           "total_error_mm", "share_wrong_1mm"], {"shadow_res": 0, "share_wrong_1mm": 3})
    else:
        L.append("(no rows)")
    L += ["", f"![thickness]({charts.get('thickness_error.png', '')})", "",
          "### Shadow-map resolution and depth bias (fitted depth-map model)", ""]
    sm = table[table["experiment"] == "shadowmap"] if not table.empty else table
    L += _table_md(sm.sort_values(["scene", "shadow_res", "bias"]) if not sm.empty else sm,
                   ["scene", "shadow_res", "bias", "thickness", "delta_e00", "look_score"] if "thickness" in sm
                   else ["scene", "shadow_res", "bias", "delta_e00", "look_score"], {"shadow_res": 0})
    L += ["", f"![shadow map]({charts.get('shadowmap_resolution.png', '')})", "",
          "### The seed's RGB8-encoded depth, with and without dithering", ""]
    fe = table[table["experiment"] == "fog_encoding"] if not table.empty else table
    L += _table_md(fe, ["bits", "dither", "step_mm", "max_faces", "thickness_rmse_mm", "thickness_bias_mm",
                        "distinct_levels", "overflow_share", "delta_e00"],
                   {"bits": 0, "max_faces": 0, "distinct_levels": 0, "step_mm": 3, "thickness_rmse_mm": 3,
                    "thickness_bias_mm": 3, "overflow_share": 3})
    L += ["", f"![fog encoding]({charts.get('fog_encoding.png', '')})", "",
          "### Texture-space diffusion at UV seams and under stretch", ""]
    tu = table[table["experiment"] == "tsd_uv"] if not table.empty else table
    L += _table_md(tu, ["scene", "uv", "edge", "stretch", "delta_e00", "delta_e00_seam", "delta_e00_rest",
                        "seam_share", "look_score"], {"seam_share": 3})
    L += ["", f"![tsd uv]({charts.get('tsd_uv.png', '')})", "", "### Light direction", ""]
    ld = table[table["experiment"] == "light_direction"] if not table.empty else table
    if not ld.empty:
        piv = ld.pivot_table(index="model", columns="direction", values="delta_e00", sort=False).reset_index()
        cols = ["model"] + [d for d in ("front", "side", "grazing", "back") if d in piv]
        L += ["ΔE00 on each test light (models trained on the scene's ring):", ""]
        L += _table_md(piv, cols)
    L += ["", f"![light direction]({charts.get('light_direction.png', '')})", "",
          "### Ground-truth noise: training spp", ""]
    gn = table[table["experiment"] == "gt_noise"] if not table.empty else table
    L += _table_md(gn.sort_values(["model", "train_spp"]) if not gn.empty else gn,
                   ["model", "train_spp", "delta_e00", "look_score", "floor_delta_e00"], {"train_spp": 0})
    L += ["", f"![gt noise]({charts.get('gt_noise.png', '')})", "", "### Initialisation: restart spread", ""]
    rs = table[table["experiment"] == "restarts"] if not table.empty else table
    L += _table_md(rs, ["model", "restarts", "delta_e00", "delta_e00_min", "delta_e00_max", "delta_e00_std",
                        "param_rel_spread"], {"restarts": 0, "param_rel_spread": 3})
    L += ["", f"![restarts]({charts.get('restarts.png', '')})", "",
          "## 4. Model selection", "",
          "`--model auto` keeps the cheapest candidate (by measured time per frame) whose held-out error "
          "is within max(2 % of the best, the noise floor) of the best candidate.", ""]
    if summary:
        counts = {}
        for s in summary:
            counts[s["auto"]] = counts.get(s["auto"], 0) + 1
        L += ["| chosen model | cases |", "|---|---|"] + [f"| {k} | {v} |" for k, v in
                                                           sorted(counts.items(), key=lambda kv: -kv[1])]
    L += ["", f"![model selection]({charts.get('model_selection.png', '')})", ""]
    if failed:
        L += ["## Tasks that failed", ""] + [f"- `{f['key']}`: {f['error']}" for f in failed] + [""]
    text = "\n".join(L) + "\n"
    path = os.path.join(out, "RESULTS.md")
    imageio.atomic_write(path, lambda tmp: open(tmp, "w").write(text))
    return path
