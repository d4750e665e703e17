"""The memory estimate (issue 30): at least the measured peak of a real fit, refused before any
work when it exceeds the machine's available memory, naming the flag that costs most.

The measured run is a fresh ``difftrans fit`` process (``os.wait4`` reads its own peak RSS) with
an empty cache, so its passes are built, not loaded; the refusals go through ``difftrans.cli``.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from difftrans.passes import memory
from difftrans.passes.memory import check_memory, estimate_memory
from tests.test_cli_hardening import refused, scene_file, tree

#: runs argv[1:] and prints its exit code and peak RSS (KiB) last: a child forked from this small
#: launcher, not from the test worker, whose resident pages a forked child would count as its own
#: until it execs (a 5 GB worker made a 1 GB fit read 4.8 GB)
LAUNCHER = ("import os, subprocess, sys\n"
            "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)\n"
            "_, st, ru = os.wait4(p.pid, 0)\n"
            "print(os.waitstatus_to_exitcode(st), ru.ru_maxrss, file=sys.stderr)")


def _peak_rss(cmd: list[str], env: dict) -> tuple[int, int, str]:
    r = subprocess.run([sys.executable, "-c", LAUNCHER, *cmd], env=env, capture_output=True,
                       text=True, timeout=600)
    code, kib = r.stderr.split()[-2:]
    return int(code), int(kib) * 1024, r.stderr


def test_estimate_is_at_least_the_measured_peak_of_a_fit(tmp_path):
    scene = scene_file(str(tmp_path), lights=("key", "fill", "rim"))
    env = dict(os.environ, DIFFTRANS_CACHE=str(tmp_path / "cache"))
    shadow, uv, ss = 1024, 32, 2
    code, peak, err = _peak_rss([sys.executable, "-m", "difftrans", "fit", scene, "--out",
                                 str(tmp_path / "o"), "--model", "wrap", "--spp", "4", "--score-spp", "4",
                                 "--no-adaptive", "--steps", "10", "--shadow-res", str(shadow),
                                 "--uv-res", str(uv), "--supersample", str(ss)], env)
    assert code == 0, err
    est = estimate_memory((12, 12), 3, ss, shadow, uv, uv="none")
    # the light maps grow it: 3 × 1024² texels; the estimate covers the peak but not tenfold
    assert peak <= est["total"] < 4 * peak, (peak / 2**20, {k: v / 2**20 for k, v in est.items()})


def test_each_field_grows_its_own_part():
    base = estimate_memory((64, 64), 2, 1, 512, 128)
    for kw, part in (({"shadow_resolution": 1024}, "shadow_resolution"),
                     ({"uv_resolution": 256}, "uv_resolution"), ({"supersample": 2}, "supersample")):
        args = {"resolution": (64, 64), "n_lights": 2, "supersample": 1, "shadow_resolution": 512,
                "uv_resolution": 128, **kw}
        grown = estimate_memory(**args)
        assert grown[part] == 4 * base[part] and grown["total"] > base["total"]
    assert estimate_memory((64, 64), 2, 1, 512, 128, uv="none")["uv_resolution"] == 0
    assert 0 < estimate_memory((64, 64), 2, 1, 512, 128, uv="maps")["uv_resolution"] < base["uv_resolution"]


def test_refused_above_the_available_share_naming_the_costliest_field():
    with pytest.raises(ValueError, match=r"^shadow_resolution: .*GiB.*available"):
        check_memory((16, 16), 3, 1, 8192, 128, available=10 << 30)
    with pytest.raises(ValueError, match=r"^uv_resolution: "):
        check_memory((16, 16), 3, 1, 64, 4096, available=10 << 30)
    est = check_memory((16, 16), 3, 1, 512, 128, available=10 << 30)  # the defaults fit
    assert est["total"] < memory.MEMORY_SHARE * (10 << 30)
    assert memory.available_memory() is None or memory.available_memory() > 0


@pytest.mark.parametrize("flags,flag", [(["--shadow-res", "8192"], "--shadow-res"),
                                        (["--uv-res", "4096", "--model", "tsd"], "--uv-res")])
def test_fit_refuses_before_the_work_and_says_which_flag(flags, flag, tmp_path, capsys, monkeypatch):
    import difftrans.fit
    import difftrans.truth

    def boom(*a, **k):
        raise ZeroDivisionError("the work started: the check should have come first")

    monkeypatch.setattr(difftrans.fit, "fit_scene", boom)
    monkeypatch.setattr(difftrans.truth, "render_truth", boom)
    monkeypatch.setattr(memory, "available_memory", lambda: 8 << 30)
    scene = scene_file(str(tmp_path), lights=("key", "fill", "rim"))
    before = tree(tmp_path)
    refused(["fit", scene, "--out", tmp_path / "o", *flags], capsys, flag, "GiB", "available", "lower")
    assert tree(tmp_path) == before


def test_gbuffer_counts_the_uv_maps_alone(tmp_path, capsys, monkeypatch):
    """gbuffer builds the UV maps but fits nothing on them: 4096² maps (measured 5.1 GB) fit in
    12 GiB, where a texture-space fit on them does not."""
    monkeypatch.setattr(memory, "available_memory", lambda: 12 << 30)
    assert estimate_memory((16, 16), 2, 1, 64, 4096, uv="maps")["total"] < memory.MEMORY_SHARE * (12 << 30)
    assert estimate_memory((16, 16), 2, 1, 64, 4096, uv="maps")["total"] > 5106 << 20
    with pytest.raises(ValueError, match="^uv_resolution"):
        check_memory((16, 16), 2, 1, 64, 4096, uv="model", available=12 << 30)
    refused(["gbuffer", "skin_sphere", "--out", tmp_path / "o", "--shadow-res", "8192",
             "--lights", "8"], capsys, "--shadow-res", "available")


def test_estimate_covers_every_committed_measurement():
    """Every peak measured by ``benchmarks/pass_memory.py`` (up to 6 GiB) is under the estimate,
    and none is overestimated more than twofold (the coefficients cannot silently drift)."""
    import json
    from pathlib import Path

    rows = [json.loads(ln) for ln in (Path(__file__).resolve().parents[2] / "benchmarks"
                                      / "pass_memory.jsonl").read_text().splitlines() if ln.strip()]
    assert len(rows) >= 10 and max(r["peak_rss_mib"] for r in rows) > 5000
    for r in rows:
        uv = "maps" if r["command"] == "gbuffer" else "model" if r["model"] == "tsd" else "none"
        est = estimate_memory((r["res"], r["res"]), r["lights"], r["supersample"], r["shadow_res"],
                              r["uv_res"], uv=uv)["total"] / 2**20
        assert r["exit"] == 0 and r["peak_rss_mib"] <= est < 2 * r["peak_rss_mib"], (r, est)
