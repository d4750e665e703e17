"""The study's table (CSV, Parquet, JSON) and RESULTS.md, written from the measured rows.

Every sentence of RESULTS.md that states a result is computed from the rows of ``results.*``
(:func:`claim_summary`, :func:`conclusion`); nothing is typed in by hand. A case **reaches 90 %**
only when the lower bound of its best trick's 90 % look interval is ≥ 0.9; cases whose ceiling
(the look a perfect model gets against that reference) is below 0.9 are listed apart, since
there the reference cannot show 90 %.
"""

from __future__ import annotations

import os
import platform
import warnings
from datetime import date

import numpy as np

from ..errors import FieldError

__all__ = ["write_table", "write_results_md", "claim_summary", "cost_table", "pareto_front", "conclusion",
           "frontier", "moonshot", "smallest_fit_view", "THRESHOLD", "FIT_VIEW_TOL"]

#: the claim: 90 % of the look
THRESHOLD = 0.9
_DIRS = ("front", "side", "grazing", "back")


#: the table's files and the report, inside the study's output folder
TABLE_FILES = ("results.csv", "results.parquet", "results.json")
RESULTS_FILE = "RESULTS.md"


def write_table(rows: list[dict], out: str):
    """All rows as a DataFrame, written to results.csv / results.parquet / results.json."""
    import pandas as pd

    from .. import imageio

    table = pd.DataFrame(rows)
    if not table.empty:
        table = table.sort_values(["experiment"], kind="stable").reset_index(drop=True)
        for col in [c for c in table.columns if table[c].dtype.kind == "O"]:  # one type per column
            kinds = {type(v) for v in table[col] if v is not None and v == v}
            if len(kinds) > 1:
                table[col] = [v if v is None or v != v else str(v) for v in table[col]]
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


def _ci(r, key, nd=2) -> str:
    return f"{_f(r.get(key), nd)} [{_f(r.get(key + '_lo'), nd)}, {_f(r.get(key + '_hi'), nd)}]"


def _rows(table, experiment):
    if table is None or table.empty or "experiment" not in table:
        return table.iloc[0:0] if table is not None else None
    return table[table["experiment"] == experiment]


def pareto_front(x, y) -> np.ndarray:
    """Indices of the points not dominated in (lower x, lower y), sorted by x."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    order = np.argsort(x, kind="stable")
    front, best = [], np.inf
    for i in order:
        if y[i] < best:
            front.append(i)
            best = y[i]
    return np.asarray(front, int)


def cost_table(table) -> dict:
    """{(scene, model): {"jax_ms", "glsl_ms", "res"}} from the cost rows."""
    c = _rows(table, "cost")
    out = {}
    if c is None or c.empty:
        return out
    for _, r in c.iterrows():
        out[(r["scene"], r["model"])] = {"jax_ms": float(r["jax_ms"]),
                                         "glsl_ms": float(r.get("glsl_ms", np.nan)), "res": r["res"]}
    return out


#: a fit view is enough when no larger one measured moves the held-out look by more than this
FIT_VIEW_TOL = 0.01


def smallest_fit_view(rows, tol: float = FIT_VIEW_TOL) -> dict:
    """The fit resolution the measurements support (issue 24's rule): per (case, model), the
    smallest fit view whose held-out look is within ``tol`` of the look at every larger view
    measured (so a look that dips and recovers does not stop the search early); overall, the
    largest of those choices (every case within ``tol``).

    Args:
        rows: dicts (or a DataFrame's records) with ``case`` (any key of a case), ``model``,
            ``fit_res`` and ``look``.

    Returns:
        ``{"fit_res": overall choice, "per_case": {(case, model): choice}, "largest": the
        largest view measured}``; a (case, model) measured at one view only chooses that view.

    Raises:
        ValueError: no rows, or a row without those fields.
    """
    rows = list(rows)
    if not rows:
        raise FieldError("rows", "no sensitivity rows to choose a fit view from.")
    looks: dict = {}
    for r in rows:
        try:
            key, res, look = (r["case"], r["model"]), int(r["fit_res"]), float(r["look"])
        except (KeyError, TypeError, ValueError) as exc:
            raise FieldError("rows", f"each row needs case, model, fit_res and look ({exc}).") from None
        looks.setdefault(key, {})[res] = look
    per_case = {}
    for key, by_res in looks.items():
        views = sorted(by_res)
        per_case[key] = next(v for i, v in enumerate(views)
                             if all(abs(by_res[v] - by_res[w]) <= tol + 1e-12 for w in views[i + 1:]))
    largest = max(max(v) for v in looks.values())
    return {"fit_res": max(per_case.values()), "per_case": per_case, "largest": largest}


def claim_summary(table) -> list[dict]:
    """Per case: the best trick (lowest debiased error among the candidates that are not the
    baseline), its look with interval, per-direction looks, JND share, FLIP, cost, the ceiling,
    ``auto``'s choice, the input ceiling, the oracle gap, and the verdict."""
    c = _rows(table, "claim")
    if c is None or c.empty:
        return []
    cost = cost_table(table)
    ic = _rows(table, "input_ceiling")
    orc = _rows(table, "oracle")
    out = []
    for case, sub in c.groupby("case", sort=False):
        tricks = sub[sub["role"] == "candidate"]
        if tricks.empty:
            continue
        best = tricks.loc[tricks["de"].astype(float).idxmin()].to_dict()
        auto = sub[sub["role"] == "auto"]
        auto = auto.iloc[0].to_dict() if len(auto) else {}
        scene = best["scene"]
        k = cost.get((scene, best["model"]), {})
        ka = cost.get((scene, auto.get("auto_choice", "")), {})
        # the MLP's row is the input ceiling; the gradient-boosted trees' the best learned estimate
        # (tables written before the trees have no ``learner`` column: their one row is the MLP's)
        ics = ic[ic["case"] == case] if ic is not None else ic
        icr = itr = {}
        if ics is not None:
            trees = ics["learner"].eq("trees").to_numpy() if "learner" in ics else np.zeros(len(ics), bool)
            icr = ics[~trees].iloc[0].to_dict() if (~trees).any() else {}
            itr = ics[trees].iloc[0].to_dict() if trees.any() else {}
        o = orc[orc["case"] == case] if orc is not None else None
        lo = float(best["look_lo"])
        s = {"case": case, "scene": scene, "material": best["material"], "kind": best["kind"],
             "best": best["model"], "family": best["family"],
             "look": float(best["look"]), "look_lo": lo, "look_hi": float(best["look_hi"]),
             "de": float(best["de"]), "ceiling": float(best["ceiling"]),
             "ceiling_below": bool(float(best["ceiling"]) < THRESHOLD),
             "jnd": float(best["jnd_share"]), "flip": float(best["flip"]),
             "jax_ms": k.get("jax_ms", np.nan), "glsl_ms": k.get("glsl_ms", np.nan),
             "cost_res": k.get("res", ""), "reaches": bool(lo >= THRESHOLD),
             "auto": auto.get("auto_choice", ""), "auto_look": float(auto.get("look", np.nan)),
             "auto_look_lo": float(auto.get("look_lo", np.nan)),
             "auto_look_hi": float(auto.get("look_hi", np.nan)),
             "auto_jax_ms": ka.get("jax_ms", np.nan),
             "input_ceiling": float(icr.get("look", np.nan)),
             "input_ceiling_lo": float(icr.get("look_lo", np.nan)),
             "input_ceiling_hi": float(icr.get("look_hi", np.nan)),
             "input_trees": float(itr.get("look", np.nan)),
             "input_trees_lo": float(itr.get("look_lo", np.nan)),
             "input_trees_hi": float(itr.get("look_hi", np.nan)),
             "oracle_gap": float(o["gap"].median()) if o is not None and len(o) else np.nan}
        for d in _DIRS:
            s[f"look_{d}"] = float(best.get(f"look_{d}", np.nan))
        s["moonshot"] = moonshot(tricks, cost, scene, icr)
        out.append(s)
    return out


def moonshot(tricks, cost: dict, scene: str, input_ceiling: dict) -> dict:
    """The cheapest trick (by JAX ms per frame, else the candidate order) whose look interval's
    lower bound is ≥ 0.9; else the best trick and how far short its look is; and whether the
    input ceiling allows 0.9 (``allows``: True when the regressor's interval reaches 0.9; False
    when it stays below 0.9 while the regressor is at least as good as the best trick (the upper
    bound of its interval at or above the best trick's look: not measurably worse), so that it
    bounds the tricks; None when it is measurably below the best trick: no bound there, or no
    regressor)."""
    t = tricks.copy()
    t["_ms"] = [cost.get((scene, m), {}).get("jax_ms", np.nan) for m in t["model"]]
    t["_order"] = t["_ms"].fillna(np.inf) if t["_ms"].notna().any() else t.get("auto_rank", 0)
    ok = t[t["look_lo"].astype(float) >= THRESHOLD].sort_values(["_order", "auto_rank"])
    hi = float(input_ceiling.get("look_hi", np.nan))
    best_look = float(t.loc[t["de"].astype(float).idxmin(), "look"])
    bounds = np.isfinite(hi) and hi >= best_look
    allows = True if np.isfinite(hi) and hi >= THRESHOLD else (False if bounds else None)
    if len(ok):
        r = ok.iloc[0]
        return {"model": r["model"], "reached": True, "look": float(r["look"]), "short": 0.0,
                "ms": float(r["_ms"]), "allows": allows}
    r = t.loc[t["de"].astype(float).idxmin()]
    return {"model": r["model"], "reached": False, "look": float(r["look"]),
            "short": float(THRESHOLD - float(r["look"])), "ms": float(r["_ms"]), "allows": allows}


def conclusion(summary: list[dict]) -> str:
    """The conclusion paragraph, computed from the per-case summary."""
    if not summary:
        return "No claim rows were computed in this sweep."
    obj = [s for s in summary if s["kind"] != "fog"]
    fog = [s for s in summary if s["kind"] == "fog"]
    n = len(obj)
    measurable = [s for s in obj if not s["ceiling_below"]]
    apart = [s for s in obj if s["ceiling_below"]]
    reach = [s for s in measurable if s["reaches"]]
    looks = np.array([s["look"] for s in obj]) if obj else np.array([np.nan])
    parts = []
    if n:
        parts.append(
            f"Across {n} object case{'s' if n != 1 else ''}, the best fitted trick reaches 90 % of "
            f"the look (the lower bound of its 90 % interval ≥ 0.9, on lights the fit never saw) in "
            f"{len(reach)} of the {len(measurable)} case{'s' if len(measurable) != 1 else ''} whose "
            f"reference can show it; the median best look is {np.nanmedian(looks):.2f} "
            f"(range {np.nanmin(looks):.2f} to {np.nanmax(looks):.2f}).")
        if apart:
            parts.append(f"In {len(apart)} case{'s' if len(apart) != 1 else ''} the ceiling is below "
                         "0.9, so no model could be shown to reach it there: "
                         + ", ".join(s["case"] for s in apart[:8]) + (" …" if len(apart) > 8 else "") + ".")
        fams = {}
        for s in obj:
            fams[s["family"]] = fams.get(s["family"], 0) + 1
        top = sorted(fams.items(), key=lambda kv: -kv[1])[0]
        parts.append(f"The family most often best is {top[0]} ({top[1]} of {n}).")
        ic = [s for s in obj if np.isfinite(s["input_ceiling"])]
        if ic:
            ic_reach = [s for s in ic if s["input_ceiling_lo"] >= THRESHOLD]
            below = [s for s in ic if s["moonshot"]["allows"] is False]
            loose = [s for s in ic if s["moonshot"]["allows"] is None]
            parts.append(
                f"The input ceiling (a per-pixel regressor over the union of the passes and the best "
                f"tricks' images, cross-validated the same way) reaches 0.9 in {len(ic_reach)} of {len(ic)} cases (median "
                f"{np.nanmedian([s['input_ceiling'] for s in ic]):.2f}); in {len(below)} its whole "
                "interval is below 0.9 while it is at least as good as every trick (its upper bound at "
                "or above the best trick's look), so no trick built from these inputs was found to reach "
                "90 % there"
                + (f"; in {len(loose)} the regressor is measurably below the best trick and bounds nothing."
                   if loose else "."))
        gaps = [s["oracle_gap"] for s in obj if np.isfinite(s["oracle_gap"])]
        if gaps:
            parts.append(f"Fitting each light by itself (the oracle) raises the look by a median "
                         f"{np.median(gaps):.2f} over the cross-validated fit: "
                         + ("most of the shortfall is capacity (no parameter set of the family draws "
                            "the image), not generalisation." if np.median(gaps) < 0.1 else
                            "a large part of the shortfall is that one parameter set cannot serve "
                            "every light direction."))
        if reach:
            parts.append("The claim holds for: " + ", ".join(s["case"] for s in reach[:12])
                         + (" …" if len(reach) > 12 else "") + ".")
        miss = sorted((s for s in measurable if not s["reaches"]), key=lambda s: s["look"])[:4]
        if miss:
            parts.append("It fails most clearly for: " + ", ".join(
                f"{s['case']} (best {s['best']}, look {s['look']:.2f})" for s in miss) + ".")
        with warnings.catch_warnings():  # a direction class no case's lights fell in
            warnings.simplefilter("ignore", RuntimeWarning)
            dirs = {d: np.nanmedian([s[f"look_{d}"] for s in obj]) for d in _DIRS}
        dirs = {d: v for d, v in dirs.items() if np.isfinite(v)}
        if dirs:
            worst = min(dirs, key=dirs.get)
            parts.append(f"By light direction the best tricks are weakest for {worst} lights (median "
                         f"look {dirs[worst]:.2f}; " + ", ".join(f"{d} {v:.2f}" for d, v in dirs.items())
                         + ").")
    for s in fog:
        parts.append(f"The fog case ({s['case']}): best {s['best']}, look {s['look']:.2f} "
                     f"[{s['look_lo']:.2f}, {s['look_hi']:.2f}], "
                     f"{'reaches' if s['reaches'] else 'does not reach'} 90 %.")
    return " ".join(parts)


def frontier(table) -> list[dict]:
    """Per case, the Pareto frontier of (JAX ms per frame at the cost resolution, debiased error)
    over the tricks, with Mitsuba's equal-error spp and time and each frontier model's speed-up.

    Mitsuba's debiased error falls as 1/√spp (it is unbiased: its error is its noise), so the
    equal-error spp is interpolated in log-log between the sweep's points and extrapolated past
    its largest spp with E² ∝ 1/spp; its time is linear in spp."""
    c = _rows(table, "claim")
    m = _rows(table, "mitsuba")
    if c is None or c.empty:
        return []
    cost = cost_table(table)
    out = []
    for case, sub in c.groupby("case", sort=False):
        t = sub[sub["role"].isin(["candidate", "baseline"])].copy()
        scene = t["scene"].iloc[0]
        t["ms"] = [cost.get((scene, x), {}).get("jax_ms", np.nan) for x in t["model"]]
        t["glsl"] = [cost.get((scene, x), {}).get("glsl_ms", np.nan) for x in t["model"]]
        t = t[np.isfinite(t["ms"].astype(float))]
        mm = m[m["case"] == case].sort_values("spp") if m is not None and not m.empty else None
        if t.empty:
            continue
        idx = pareto_front(t["ms"].values, t["de"].values)
        for i in idx:
            r = t.iloc[i]
            eq, ms_eq = _equal_error(float(r["de"]), mm)
            out.append({"case": case, "model": r["model"], "ms": float(r["ms"]), "glsl_ms": float(r["glsl"]),
                        "de": float(r["de"]), "look": float(r["look"]), "mitsuba_spp": eq,
                        "mitsuba_ms": ms_eq, "speedup": ms_eq / float(r["ms"]) if np.isfinite(ms_eq) else np.nan})
    return out


def _equal_error(err: float, mm) -> tuple[float, float]:
    if mm is None or mm.empty or not np.isfinite(err) or err <= 0:
        return np.nan, np.nan
    spp = mm["spp"].astype(float).values
    e = mm["de"].astype(float).values
    ms = mm["ms_frame"].astype(float).values
    ok = np.isfinite(e) & (e > 0)
    spp, e, ms = spp[ok], e[ok], ms[ok]
    if not len(spp):
        return np.nan, np.nan
    if err >= e[0]:
        s = spp[0] * (e[0] / err) ** 2  # even 1 spp is better: the 1/√spp law below its first point
    elif err <= e[-1]:
        s = spp[-1] * (e[-1] / err) ** 2
    else:
        s = float(np.exp(np.interp(-np.log(err), -np.log(e), np.log(spp))))
    per_spp = ms[-1] / spp[-1]
    return float(s), float(s * per_spp)


def _table_md(df, cols, fmt=None, names=None) -> list[str]:
    if df is None or len(df) == 0:
        return ["(no rows in this sweep)"]
    fmt = fmt or {}
    names = names or {}
    lines = ["| " + " | ".join(names.get(c, c) for c in cols) + " |", "|" + "---|" * len(cols)]

    def cell(v, c):
        if isinstance(v, str):
            return v
        if isinstance(v, bool | np.bool_):
            return "yes" if v else "no"
        return _f(v, fmt.get(c, 2))

    for _, r in (df.iterrows() if hasattr(df, "iterrows") else enumerate(df)):
        lines.append("| " + " | ".join(cell(r.get(c, ""), c) for c in cols) + " |")
    return lines


def _fit_view_lines(table, cfg) -> list[str]:
    """The sentence that applies :func:`smallest_fit_view` to the sensitivity rows at their most
    training spp, against the fit view the study used."""
    d = _rows(table, "sensitivity") if not table.empty else None
    if d is None or not len(d) or "fit_res" not in d:
        return ["(no sensitivity rows: no fit view measured)"]
    d = d[d["train_spp"] == d["train_spp"].max()] if "train_spp" in d else d
    recs = [{**r, "case": f"{r.get('scene', '')}/{r.get('material', '')}"} for r in d.to_dict("records")]
    got = smallest_fit_view(recs)
    used = getattr(cfg, "fit_res", None)
    verdict = ("" if used is None else
               f" The study fitted at {used} px: " + ("supported." if used >= got["fit_res"] else
                                                     f"**below** the {got['fit_res']} px these rows ask for."))
    return [f"By these rows the smallest fit view whose look is within {FIT_VIEW_TOL} of every larger "
            f"one measured (up to {got['largest']} px) is **{got['fit_res']} px** on every family and "
            f"material measured.{verdict}"]


def _setup_lines(table, cfg) -> list[str]:
    """How the numbers were made, read from the config and the rows."""
    from .cases import families

    case = _rows(table, "case")
    c = _rows(table, "claim")
    res = ", ".join(sorted(set(case["res"]))) if case is not None and len(case) else "–"
    cands = []
    for kind in ("object", "fog"):
        fams = families(kind, cfg.per_family, cfg.families)
        cands.append(f"{kind}: " + "; ".join(f"{f.name} ({', '.join(x.label for x in f.candidates)})"
                                             for f in fams))
    lines = [
        f"* **Claim views**: score view {res} px (the shorter side {min(cfg.res)} px, each preset's "
        f"aspect kept); fits on a {cfg.fit_res}-px fit view (parameters are physical, so each fold's "
        "parameters are rendered and scored at the claim resolution; the `sensitivity` rows measure "
        f"what that costs). Training ground truth {cfg.spp} spp; light maps {cfg.shadow_res}², atlas "
        f"{cfg.uv_res}²; Adam, {cfg.steps} steps.",
        f"* **Cross-validation by light**: {cfg.folds} folds, each holding out lights spread over the "
        "directions (`difftrans/fit/folds.py`: lights ranked by their angle to the view, dealt "
        "boustrophedon), so every light is scored exactly once by a fit that never saw it. Lights: "
        "each preset's ring (front, side, grazing and back lights) plus one light straight above.",
        f"* **References**: two independent halves per light, rendered progressively from "
        f"{cfg.min_score_spp} spp until the look interval is ±{cfg.target} per light (`rule`), stops "
        f"shrinking (`spread`) or the cap of {cfg.score_spp} spp (`cap`); Russian roulette per medium "
        "(no roulette below the depth the medium's paths need).",
        "* **Scores**: debiased look 1 − E(trick)/E(best-fit Lambert) with 90 % paired bootstrap "
        "intervals over 8-px tiles × lights, per direction class; the ceiling is the look a perfect "
        "model gets against the same reference. A case **reaches 90 %** only when the interval's lower "
        "bound is ≥ 0.9.",
        "* **Candidates** (the registry's quick list, at most "
        f"{cfg.per_family if cfg.per_family else 'all'} per family, cheapest first; a family without "
        "`auto` candidates at its defaults): " + " | ".join(cands) + ".",
    ]
    shape = getattr(cfg, "shape_families", None)
    if shape is not None and len(cfg.scenes) > 1:
        left = [f.name for f in families("object", cfg.per_family, cfg.families) if f.name not in shape]
        if left:
            lines.append(f"* **On the other shapes** ({', '.join(cfg.scenes[1:])}) the sweep leaves out "
                         f"{', '.join(left)} to fit its budget (the slowest-fitting families, weak on the "
                         "sphere: see `StudyConfig.shape_families`); the sphere, the dielectric and the fog "
                         "cases fit every family.")
    if c is not None and len(c):
        lines.append(f"* {c['case'].nunique()} cases; rows per experiment: "
                     + ", ".join(f"{k} {v}" for k, v in table["experiment"].value_counts().items()) + ".")
    return lines


def _claim_lines(summary) -> list[str]:
    head = ("| case | best trick | look [90 % CI] | ceiling | front | side | grazing | back | JND share "
            "| FLIP | JAX ms | GLSL ms | auto chose | auto look [90 % CI] | reaches 90 % |")
    sep = "|" + "---|" * 15

    def line(s):
        return (f"| {s['case']} | {s['best']} | {s['look']:.2f} [{s['look_lo']:.2f}, {s['look_hi']:.2f}] | "
                f"{_f(s['ceiling'])} | " + " | ".join(_f(s[f'look_{d}']) for d in _DIRS)
                + f" | {_f(s['jnd'])} | {_f(s['flip'], 3)} | {_f(s['jax_ms'], 1)} | {_f(s['glsl_ms'], 1)} | "
                f"{s['auto']} | {_f(s['auto_look'])} [{_f(s['auto_look_lo'])}, {_f(s['auto_look_hi'])}] | "
                f"{'**yes**' if s['reaches'] else 'no'} |")

    ok = [s for s in summary if not s["ceiling_below"]]
    apart = [s for s in summary if s["ceiling_below"]]
    res = next((s["cost_res"] for s in summary if s["cost_res"]), "the cost resolution")
    lines = [f"Times are ms per frame (one light) at {res} on this machine: JAX forward "
             "(`jit`, after warm-up) and the exported GLSL on the GL driver (llvmpipe here), each cost "
             "task measured alone (before the sweep's pool starts).", "",
             head, sep] + [line(s) for s in ok]
    lines += ["", "Cases whose ceiling is below 0.9 (the reference cannot show 90 % there; listed "
              "apart):", ""]
    lines += ([head, sep] + [line(s) for s in apart]) if apart else ["(none)"]
    return lines


def _family_lines(table) -> list[str]:
    c = _rows(table, "claim")
    if c is None or c.empty:
        return ["(no rows)"]
    c = c[c["role"].isin(["candidate", "baseline"])]
    cost = cost_table(table)
    c = c.assign(jax_ms=[cost.get((s, m), {}).get("jax_ms", np.nan) for s, m in zip(c["scene"], c["model"],
                                                                                   strict=True)],
                 reach=c["look_lo"].astype(float) >= THRESHOLD)
    agg = c.groupby("model", sort=False).agg(
        family=("family", "first"), cases=("look", "size"), look=("look", "median"),
        reaches=("reach", "mean"), front=("look_front", "median"), side=("look_side", "median"),
        grazing=("look_grazing", "median"), back=("look_back", "median"),
        jnd=("jnd_share", "median"), flip=("flip", "median"), ms=("jax_ms", "median"),
        params=("n_params", "median")).reset_index()
    return _table_md(agg, ["model", "family", "cases", "look", "reaches", "front", "side", "grazing",
                           "back", "jnd", "flip", "ms", "params"],
                     {"cases": 0, "flip": 3, "ms": 2, "params": 0})


def _oracle_lines(table) -> list[str]:
    o = _rows(table, "oracle")
    if o is None or o.empty:
        return ["(no oracle rows in this sweep)"]
    agg = o.groupby("family", sort=False).agg(cases=("gap", "size"), cv=("cv_look", "median"),
                                              oracle=("look", "median"), gap=("gap", "median"),
                                              gap_max=("gap", "max")).reset_index()
    return (["Per family, medians over the cases (`oracle`: the family fitted on each scored light by "
             "itself; `cv`: cross-validated; `gap` = oracle − cv):", ""]
            + _table_md(agg, ["family", "cases", "cv", "oracle", "gap", "gap_max"], {"cases": 0}))


def _oracle_case_lines(table) -> list[str]:
    """Per case and family: the cross-validated and the oracle look side by side, with the cost."""
    o = _rows(table, "oracle")
    if o is None or o.empty:
        return []
    cost = cost_table(table)
    lines = ["Per case (each family's best cross-validated candidate; JAX ms per frame from the cost "
             "rows):", "", "| case | family | model | cv look [90 % CI] | oracle look [90 % CI] | gap | JAX ms |",
             "|" + "---|" * 7]
    for _, r in o.iterrows():
        ms = cost.get((r["scene"], r["model"]), {}).get("jax_ms", np.nan)
        lines.append(f"| {r['case']} | {r['family']} | {r['model']} | {_ci(r, 'cv_look')} | {_ci(r, 'look')} "
                     f"| {_f(r['gap'])} | {_f(ms, 1)} |")
    return lines


def _moonshot_lines(summary) -> list[str]:
    lines = ["| case | input ceiling look [90 % CI] | moonshot | its look | short of 0.9 | JAX ms | "
             "input ceiling allows 0.9 |", "|" + "---|" * 7]
    for s in summary:
        m = s["moonshot"]
        allow = ("not a bound (below the best trick)" if m["allows"] is None and np.isfinite(s["input_ceiling"])
                 else "–" if m["allows"] is None else ("yes" if m["allows"] else "**no**"))
        what = (f"cheapest reaching 0.9: {m['model']}" if m["reached"] else f"best: {m['model']}")
        lines.append(f"| {s['case']} | {_f(s['input_ceiling'])} [{_f(s['input_ceiling_lo'])}, "
                     f"{_f(s['input_ceiling_hi'])}] | {what} | {_f(m['look'])} | {_f(m['short'])} | "
                     f"{_f(m['ms'], 1)} | {allow} |")
    return lines


def _speed_lines(table) -> list[str]:
    f = frontier(table)
    if not f:
        return ["(no speed rows in this sweep)"]
    return _table_md(f, ["case", "model", "ms", "glsl_ms", "de", "look", "mitsuba_spp", "mitsuba_ms",
                         "speedup"],
                     {"ms": 2, "glsl_ms": 2, "mitsuba_spp": 1, "mitsuba_ms": 0, "speedup": 0},
                     {"ms": "JAX ms", "glsl_ms": "GLSL ms", "de": "debiased ΔE*ab",
                      "mitsuba_spp": "Mitsuba equal-error spp", "mitsuba_ms": "Mitsuba ms",
                      "speedup": "speed-up ×"})


def _cost_lines(table) -> list[str]:
    k = _rows(table, "case")
    if k is None or k.empty:
        return ["(no case rows)"]
    cols = ["case", "res", "truth_seconds", "fit_seconds", "oracle_seconds", "ceiling_seconds",
            "refine_seconds", "case_seconds", "score_spp_min", "score_spp_max", "stopped"]
    lines = _table_md(k, cols, {"truth_seconds": 0, "fit_seconds": 0, "oracle_seconds": 0,
                                "ceiling_seconds": 0, "refine_seconds": 0, "case_seconds": 0,
                                "score_spp_min": 0, "score_spp_max": 0})
    key = "task" if "task" in table else "experiment"
    total = (float(table.drop_duplicates(subset=[key])["task_seconds"].sum()) if "task_seconds" in table
             else float("nan"))
    lines += ["", f"Ground truth (cumulative Mitsuba render seconds of the training and reference "
              f"streams, whether rendered in this run or read from the cache): "
              f"{float(k['truth_seconds'].sum()):.0f} s; fits {float(k['fit_seconds'].sum()):.0f} s, "
              f"oracles {float(k['oracle_seconds'].sum()):.0f} s, input ceilings "
              f"{float(k['ceiling_seconds'].sum()):.0f} s; claim tasks {float(k['case_seconds'].sum()):.0f} s "
              f"of the {total:.0f} s of task wall time of the whole sweep (summed over its tasks; "
              "parallel workers overlap)."]
    return lines


def sweep_status(table, planned: list) -> list[str]:
    """Lines on how much of the planned sweep the rows cover: finished tasks per kind, the claim
    cases still to run and their cost extrapolated from the finished tasks' median seconds."""
    key = "task" if "task" in table else None
    done = set(table[key]) if key and not table.empty else set()
    kinds: dict[str, list[int]] = {}
    for t in planned:
        kinds.setdefault(t.kind, [0, 0])
        kinds[t.kind][1] += 1
        kinds[t.kind][0] += t.key in done
    n_done, n_all = sum(v[0] for v in kinds.values()), sum(v[1] for v in kinds.values())
    if n_done == n_all:
        return [f"Every one of the sweep's {n_all} tasks is finished."]
    per_kind = {}
    if key and "task_seconds" in table and not table.empty:
        first = table.drop_duplicates(subset=[key])
        kind_of = {t.key: t.kind for t in planned}
        per_kind = first.assign(_kind=first[key].map(kind_of)).groupby("_kind")["task_seconds"].median().to_dict()
    todo = [t for t in planned if t.key not in done]
    known = [t for t in todo if t.kind in per_kind]
    est = sum(float(per_kind[t.kind]) for t in known)
    missing = [f"{t.params.get('scene')}/{t.params.get('material') or 'fog'}" for t in todo if t.kind == "claim"]
    lines = [f"**This sweep is not finished**: {n_done} of its {n_all} tasks are ("
             + ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in kinds.items()) + "); every table below covers "
             "the finished tasks only."]
    if known:
        unknown = len(todo) - len(known)
        lines.append((f"The {len(todo)} remaining tasks" if not unknown else
                      f"{len(known)} of the {len(todo)} remaining tasks") + f" cost about {est / 3600:.2f} h of task "
                     "time by the median of the finished tasks of their kind (summed over tasks; parallel "
                     "workers overlap)" + (f"; {unknown} more are of kinds with no finished task yet" if unknown
                                           else "") + ". Rerun the command above to resume.")
    if missing:
        lines.append("Claim cases still to run: " + ", ".join(missing) + ".")
    return lines


def write_results_md(table, out: str, cfg, chart_files: list[str], failed: list,
                     command: str | None = None, status: list[str] | None = None) -> str:
    from .. import imageio

    summary = claim_summary(table) if not table.empty else []
    rel = lambda p: os.path.relpath(p, out)  # noqa: E731
    ch = {os.path.basename(p): rel(p) for p in chart_files}

    def img(name, alt):
        return [f"![{alt}]({ch.get(name, '')})", ""]

    def sub(experiment, cols, fmt=None, sort=None):
        d = _rows(table, experiment) if not table.empty else None
        if d is not None and len(d) and sort:
            d = d.sort_values([s for s in sort if s in d])
        return _table_md(d, [x for x in cols if d is None or x in d], fmt)

    cmd = command or cfg.command(out)
    L = [
        "# Does a cheap trick give 90 % of the look of a full BSSRDF?", "",
        f"Generated by `{cmd}` on {date.today()} ({platform.machine()}, {os.cpu_count()} CPU cores) "
        "from the rows of `results.csv` in this folder (every number below is read from it).", "",
        *_setup_lines(table, cfg), "",
        *[x for line in (status or []) for x in (line, "")],
        "## Conclusion", "", conclusion(summary), "",
        "## 1. The claim table", "", *_claim_lines(summary), "",
        *img("claim_look.png", "best look per case"),
        "### Per candidate over the cases (medians; `reaches` = share of cases whose interval is above 0.9)",
        "", *_family_lines(table), "", *img("family_look.png", "look per family"),
        "## 2. Capacity versus generalisation (oracle fits)", "", *_oracle_lines(table), "",
        *_oracle_case_lines(table), "",
        *img("oracle_gap.png", "oracle vs cross-validated look"),
        "## 3. The input ceiling and the moonshot row", "",
        "The input ceiling is a per-pixel regressor (an MLP over the union of the passes: n·l, v·l, n·v, "
        "shadow, depth-map and view thickness, curvature, local thickness, irradiance blurred at 0.5–8 mm "
        "in texture and screen space, and the images of the case's best cross-validated tricks, stacked "
        "as bases that it starts from) trained on each fold's training lights and scored on its held-out "
        "ones like the tricks (`difftrans/study/ceiling.py`). Where its interval stays below 0.9, no trick "
        "reading these inputs reaches 90 % — provided the regressor is at least as good as the best trick "
        "there (where it is not, it bounds nothing and the row says so). The moonshot is the cheapest trick "
        "whose interval reaches 0.9, else the best and how far short it is.", "", *_moonshot_lines(summary), "",
        "## 4. Speed versus accuracy", "",
        "Per case, the tricks on the Pareto frontier of (JAX ms per frame, debiased error) and the Mitsuba "
        "spp that has the same error (Mitsuba's error is its noise, ∝ 1/√spp: interpolated between its "
        "measured spp, extrapolated with that law), its time per frame at the same resolution (from the "
        "measured ns per sample of the references) and the speed-up.", "",
        *_speed_lines(table), "", *img("speed_accuracy.png", "speed vs accuracy"),
        "## 5. Failure modes", "",
        "### Light direction", "",
        "Per-direction looks of every candidate are in the claim rows (`look_front` … `look_back`); the "
        "chart shows their medians over the cases per family.", "",
        *img("direction_look.png", "look per light direction"),
        "### The Russian-roulette bias of the old study (a documented pitfall)", "",
        "The old study's references used `rr_depth 5`: in high-albedo media (here the table's material) "
        "the deep paths that carry light through the object are almost never sampled. Region means "
        "over a reference without roulette (ratio ± standard error), and the share of dark-half pixels "
        "that are exactly zero:", "",
        *sub("rr_bias", ["material", "setting", "rr_depth", "zeros", "dark_ratio", "dark_se",
                         "bright_ratio", "band_ratio", "var_dark", "seconds"],
             {"zeros": 3, "dark_ratio": 3, "dark_se": 3, "bright_ratio": 3, "band_ratio": 3,
              "var_dark": 4, "seconds": 1}), "",
        "### Training ground truth: spp and fit resolution", "",
        *sub("sensitivity", ["material", "model", "fit_res", "train_spp", "look", "look_lo", "look_hi", "de"],
             {"fit_res": 0, "train_spp": 0}, ["material", "model", "fit_res", "train_spp"]), "",
        *_fit_view_lines(table, cfg), "",
        *img("sensitivity.png", "training spp sensitivity"),
        "### Depth-map thickness: concavity and thin parts", "",
    ]
    t = _rows(table, "thickness") if not table.empty else None
    if t is not None and len(t):
        g = t.groupby(["scene", "shadow_res"], as_index=False)[
            ["sampling_error_mm", "technique_error_mm", "total_error_mm", "share_wrong_1mm",
             "min_inside_mm"]].mean()
        L += _table_md(g, ["scene", "shadow_res", "sampling_error_mm", "technique_error_mm",
                           "total_error_mm", "share_wrong_1mm", "min_inside_mm"],
                       {"shadow_res": 0, "share_wrong_1mm": 3})
    else:
        L.append("(no rows)")
    L += ["", *img("thickness_error.png", "thickness"),
          "### Shadow-map resolution, depth bias and thickness source (fitted depth-map probe)", "",
          *sub("shadowmap", ["scene", "model", "shadow_res", "bias", "thickness", "look", "look_lo",
                             "look_hi", "look_back", "de"], {"shadow_res": 0},
               ["scene", "thickness", "shadow_res", "bias"]), "",
          *img("shadowmap.png", "shadow map"),
          "### UV seams, stretch and atlas resolution (fitted texture-space probe)", "",
          *sub("tsd_uv", ["scene", "model", "uv", "edge", "stretch", "uv_res", "look", "look_lo", "look_hi",
                          "de00_seam", "de00_rest", "seam_share"], {"uv_res": 0, "seam_share": 3}), "",
          *img("tsd_uv.png", "tsd uv"),
          "### Initialisation: restart spread per family", "",
          *sub("restarts", ["family", "model", "restarts", "de00", "de00_min", "de00_max", "de00_std",
                            "param_rel_spread"], {"restarts": 0, "param_rel_spread": 3}), "",
          *img("restarts.png", "restarts"),
          "### The seed's RGB8-encoded fog depth, with and without dithering", "",
          *sub("fog_encoding", ["bits", "dither", "step_mm", "max_faces", "thickness_rmse_mm",
                                "thickness_bias_mm", "distinct_levels", "overflow_share", "de00"],
               {"bits": 0, "max_faces": 0, "distinct_levels": 0, "step_mm": 3, "thickness_rmse_mm": 3,
                "thickness_bias_mm": 3, "overflow_share": 3}), "",
          *img("fog_encoding.png", "fog encoding"),
          "## 6. Model selection (`--model auto`)", "",
          "The cheapest candidate (registry order) whose paired-bootstrap upper bound on E − E_best is under "
          "the margin (0.5 debiased ΔE*ab); the claim table shows its look with its interval.", ""]
    if summary:
        counts = {}
        for s in summary:
            counts[s["auto"]] = counts.get(s["auto"], 0) + 1
        L += ["| chosen | cases |", "|---|---|"] + [f"| {k} | {v} |" for k, v in
                                                    sorted(counts.items(), key=lambda kv: -kv[1])]
    L += ["", *img("model_selection.png", "model selection"),
          "## 7. Study cost", "", *_cost_lines(table), "", *img("study_cost.png", "study cost"),
          "Rerun or resume: `difftrans study --out DIR` (finished tasks are kept in `DIR/tasks/` and never "
          "recomputed; renders and passes are in the render cache). On a Dask cluster: start a scheduler "
          "and workers that share the checkout, `DIR` and `DIFFTRANS_CACHE` (e.g. `dask scheduler` and "
          "`dask worker tcp://HOST:8786 --nthreads 1`), then `difftrans study --out DIR --scheduler "
          "tcp://HOST:8786`; an interrupted cluster run resumes the same way.", ""]
    if failed:
        L += ["## Tasks that failed", ""] + [f"- `{f['key']}`: {f['error']}" for f in failed] + [""]
    text = "\n".join(L) + "\n"
    path = os.path.join(out, RESULTS_FILE)
    imageio.atomic_write(path, lambda tmp: open(tmp, "w").write(text))
    return path
