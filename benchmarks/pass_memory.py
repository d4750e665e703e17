"""Peak resident memory of real ``difftrans fit`` runs against the map sizes, to calibrate the
estimate the command line refuses by (``difftrans.passes.memory``).

    python benchmarks/pass_memory.py [--out benchmarks/pass_memory.jsonl] [--skip N] [--gbuffer]

Each run is a fresh process (``os.wait4`` reads its own peak RSS, children included by the
kernel's accounting of that process) with an empty cache folder, so the passes are built, not
loaded: a 10 mm skin1 sphere with three point lights (the hardening probe's scene, 16² px
unless a row says otherwise),
``--spp 4 --score-spp 4 --no-adaptive --steps 20``, over light-map and UV-map sizes. A row:
the flags, the peak RSS (MiB) and seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

SCENE = """[scene]
name = "probe"
[mesh]
shape = "sphere"
radius = 10.0
subdivisions = 3
[material]
preset = "skin1"
[camera]
origin = [0.0, 0.0, 60.0]
resolution = [16, 16]
[[lights]]
name = "key"
position = [0.0, 0.0, 80.0]
intensity = 4000.0
[[lights]]
name = "fill"
position = [60.0, 0.0, 50.0]
intensity = 4000.0
[[lights]]
name = "rim"
position = [-60.0, 0.0, 50.0]
intensity = 4000.0
"""

#: (model, --shadow-res, --uv-res, --supersample, image side, lights); the texture-space fit
#: (tsd) at 1024² UV texels took 1318 s, so larger UV maps are measured by gbuffer alone
RUNS = [("wrap", 64, 64, 1, 16, 3), ("wrap", 1024, 64, 1, 16, 3), ("wrap", 2048, 64, 1, 16, 3),
        ("wrap", 4096, 64, 1, 16, 3), ("tsd", 64, 1024, 1, 16, 3), ("tsd", 64, 512, 1, 16, 3),
        ("wrap", 64, 64, 8, 16, 3), ("wrap", 64, 64, 4, 128, 3),
        ("wrap", 64, 64, 1, 256, 3), ("tsd", 64, 64, 1, 256, 3),
        ("wrap", 4096, 64, 1, 16, 2), ("wrap", 2048, 64, 1, 16, 2)]


def peak_rss(cmd: list[str], env: dict) -> tuple[int, float, int]:
    """(exit code, seconds, peak RSS in bytes) of ``cmd``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, time.perf_counter() - t0, usage.ru_maxrss * 1024


#: ``difftrans gbuffer skin_sphere --res 16 16 --shadow-res 64 --lights 2`` at these --uv-res
GBUFFER_UV = (1024, 2048, 4096)


def gbuffer_rows(tmp: str):
    """The UV maps alone (built and written, nothing fitted on them)."""
    for uv in GBUFFER_UV:
        env = dict(os.environ, DIFFTRANS_CACHE=tempfile.mkdtemp(dir=tmp))
        cmd = [sys.executable, "-m", "difftrans", "gbuffer", "skin_sphere", "--out",
               tempfile.mkdtemp(dir=tmp), "--res", "16", "16", "--shadow-res", "64", "--uv-res",
               str(uv), "--lights", "2"]
        code, secs, rss = peak_rss(cmd, env)
        yield {"command": "gbuffer", "shadow_res": 64, "uv_res": uv, "supersample": 1, "res": 16,
               "lights": 2, "exit": code, "seconds": round(secs, 1), "peak_rss_mib": round(rss / 2**20, 1)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "pass_memory.jsonl"))
    ap.add_argument("--skip", type=int, default=0, help="start at this row of RUNS (resume)")
    ap.add_argument("--gbuffer", action="store_true", help="only the gbuffer rows (UV maps alone)")
    args = ap.parse_args()
    if args.gbuffer:
        with tempfile.TemporaryDirectory() as tmp:
            for row in gbuffer_rows(tmp):
                print(json.dumps(row), flush=True)
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")
        return
    with tempfile.TemporaryDirectory() as tmp:
        for model, shadow, uv, ss, side, lights in RUNS[args.skip:]:
            scene = os.path.join(tmp, f"probe{lights}.toml")
            with open(scene, "w") as f:
                # the first ``lights`` of the three [[lights]] tables
                f.write("[[lights]]".join(SCENE.split("[[lights]]")[:lights + 1]))
            env = dict(os.environ, DIFFTRANS_CACHE=tempfile.mkdtemp(dir=tmp))
            cmd = [sys.executable, "-m", "difftrans", "fit", scene, "--out", tempfile.mkdtemp(dir=tmp),
                   "--model", model, "--spp", "4", "--score-spp", "4", "--no-adaptive", "--steps", "20",
                   "--shadow-res", str(shadow), "--uv-res", str(uv), "--supersample", str(ss),
                   "--res", str(side), str(side)]
            code, secs, rss = peak_rss(cmd, env)
            row = {"command": "fit", "model": model, "shadow_res": shadow, "uv_res": uv, "supersample": ss, "res": side,
                   "lights": lights, "exit": code, "seconds": round(secs, 1),
                   "peak_rss_mib": round(rss / 2**20, 1)}
            print(json.dumps(row), flush=True)
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
