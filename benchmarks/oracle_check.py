"""Issue 24's oracle check on a few claim cases: every family's oracle fit (fitted on the scored
light itself) against its cross-validated fit and against Lambert, through the study's own
:func:`difftrans.study.claim.claim` at a 64² claim view (fits at 32², 4 folds, adaptive
references up to 1024 spp, no input ceiling).

    python benchmarks/oracle_check.py [--case skin_sphere/wholemilk ...] [--json out.json]

Prints per oracle row: look [interval], the cross-validated look's lower bound, and the two
checks — oracle ≥ cross-validated lower bound − 0.02, and oracle upper bound ≥ 0 (not worse
than the best-fit Lambert); and the case's training-loss ranking (Spearman's ρ).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", action="append", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    from difftrans.study.claim import claim
    from difftrans.study.runner import StudyConfig

    cases = a.case or ["skin_sphere/wholemilk"]
    cfg = StudyConfig(res=(64, 64), ceiling=False, mitsuba_spp=(1,), cost_res=64)
    out = []
    for case in cases:
        scene, material = case.split("/")
        rows = claim({**cfg.claim_params(), "scene": scene, "material": material, "families": None})
        for r in rows:
            if r["experiment"] == "oracle":
                ok_cv = r["look"] >= r["cv_look_lo"] - 0.02
                ok_lam = r["look_hi"] >= 0.0
                print(f"{case} {r['model']:<16} oracle {r['look']:.3f} [{r['look_lo']:.3f}, {r['look_hi']:.3f}] "
                      f"cv {r['cv_look']:.3f} (lo {r['cv_look_lo']:.3f})  vs-cv {'ok' if ok_cv else 'LOW'}  "
                      f"vs-lambert {'ok' if ok_lam else 'WORSE'}", flush=True)
            if r["experiment"] == "case":
                print(f"{case} training-loss ranking: rho {r['loss_rank_spearman']:.3f} over "
                      f"{r['loss_rank_fits']} fits; fit {r['fit_seconds']:.0f} s, oracle "
                      f"{r['oracle_seconds']:.0f} s, case {r['case_seconds']:.0f} s", flush=True)
        out += rows
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
