"""Hardening of the command line (issue 15): output paths that cannot leave ``--out``, output
folders whose other files are never touched (``difftrans-outputs.json``, ``--overwrite``),
every argument and the environment checked before the work, one ``error:`` line and exit code 2
for every input problem (4 for the environment's), exit code 1 and a log file for a bug, and XLA's false
``cpu_aot_loader`` errors silenced.

Every case goes through ``difftrans.cli.main`` (in process; the XLA check in fresh processes) on
tiny scenes; the few that render use 12² pixels and 4 spp.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import types

import numpy as np
import pytest

from difftrans import cli, imageio
from difftrans.imageio import OUTPUTS_MANIFEST, OutputFolder, check_output_name, output_path

# ---- helpers ---------------------------------------------------------------------------------


def run(args: list[str], capsys) -> tuple[int, str, str]:
    """Exit code, stdout and stderr of ``difftrans ARGS``."""
    capsys.readouterr()
    try:
        code = cli.main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def refused(args, capsys, *fields: str, code: int = 2) -> str:
    """Run, expect exit code ``code`` (2: bad input; 4: the environment) with one ``error:`` line
    naming every one of ``fields``."""
    got, _, err = run(args, capsys)
    assert got == code, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for f in fields:
        assert f in err, (f, err)
    return err


def tree(root) -> dict[str, bytes]:
    """Every file under ``root`` (relative path -> bytes), the cache excluded."""
    out = {}
    for d, _, files in os.walk(root):
        if os.path.relpath(d, root).split(os.sep)[0] == "cache":
            continue
        for f in files:
            p = os.path.join(d, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = fh.read()
    return out


def scene_file(folder, lights=("key", "fill"), name="tiny", mesh=None, extra="") -> str:
    """A tiny scene TOML (12² px, a subdivision-2 sphere unless ``mesh`` is given)."""
    mesh = mesh or 'shape = "sphere"\nradius = 10.0\nsubdivisions = 2'
    positions = ([0.0, 0.0, 80.0], [60.0, 0.0, 50.0], [-60.0, 0.0, 50.0], [0.0, 60.0, 50.0])
    text = (f'[scene]\nname = "{name}"\n\n[mesh]\n{mesh}\n\n[material]\npreset = "skin1"\n\n'
            '[camera]\norigin = [0.0, 0.0, 60.0]\nresolution = [12, 12]\n\n')
    for i, lt in enumerate(lights):
        text += f'[[lights]]\nname = {json.dumps(lt)}\nposition = {positions[i]}\nintensity = 4000.0\n\n'
    path = os.path.join(folder, f"{name}.toml")
    with open(path, "w") as f:
        f.write(text + extra)
    return path


@pytest.fixture
def no_work(monkeypatch):
    """Fail loudly (exit 1, 'unexpected') if a command gets as far as loading a scene, rendering
    or fitting."""
    import difftrans.fit
    import difftrans.passes.debug
    import difftrans.scene
    import difftrans.truth

    def boom(*a, **k):
        raise ZeroDivisionError("the work started: the check should have come first")

    for mod, name in ((difftrans.scene, "load_scene"), (difftrans.truth, "render_truth"),
                      (difftrans.fit, "fit_scene"), (difftrans.passes.debug, "write_gbuffer_debug")):
        monkeypatch.setattr(mod, name, boom)


@pytest.fixture
def no_fit(monkeypatch):
    """Like ``no_work``, but the scene may load (checks that need the scene)."""
    import difftrans.fit
    import difftrans.truth

    def boom(*a, **k):
        raise ZeroDivisionError("the work started: the check should have come first")

    monkeypatch.setattr(difftrans.fit, "fit_scene", boom)
    monkeypatch.setattr(difftrans.truth, "render_truth", boom)


RENDER = ["--res", "12", "12", "--spp", "4"]


# ---- 1. every output path stays inside --out -------------------------------------------------

@pytest.mark.parametrize("name", ["../x.png", "a/b.exr", "..", ".", ".hidden", "-rf", "", "a\\b",
                                  "x\0y", "ring\u00e9.exr", "a..b", "C:x", "/abs"])
def test_output_names_that_could_leave_the_folder_are_refused(name, tmp_path):
    with pytest.raises(ValueError, match=r"^lights\[3\]\.name: .*cannot be used as a file name"):
        check_output_name(name, "lights[3].name")
    with pytest.raises(ValueError, match=r"^panel: "):
        output_path(str(tmp_path), name, "panel")
    assert list(tmp_path.iterdir()) == []


def test_plain_names_are_accepted_and_a_folder_in_the_way_is_named(tmp_path):
    for n in ("heldout_ring0.png", "light0_thickness_map.exr", "difftrans_wrap.glsl", "A-1.b_c"):
        assert output_path(str(tmp_path), n) == os.path.join(str(tmp_path), n)
    (tmp_path / "report.md").mkdir()
    with pytest.raises(ValueError, match=r"^f: .*report\.md.* is a folder"):
        output_path(str(tmp_path), "report.md", "f")


@pytest.mark.parametrize("command", ["render", "fit", "gbuffer"])
@pytest.mark.parametrize("bad", ["../../escaped", "a/b"])
def test_light_name_that_is_a_path_is_refused_and_nothing_is_written(command, bad, tmp_path, capsys,
                                                                    no_fit):
    src = tmp_path / "src"
    src.mkdir()
    path = scene_file(str(src), lights=("key", bad))
    before = tree(tmp_path)
    refused([command, path, "--out", tmp_path / "src" / "out", "--res", "12", "12"], capsys,
            "lights[1].name", "file name")
    assert tree(tmp_path) == before  # nothing escaped, nothing half-written, no --out created


# ---- 2. output folders: the user's files are never deleted ------------------------------------

def _names(folder) -> set[str]:
    return {p.name for p in folder.iterdir()}


def test_render_reuses_its_folder_and_keeps_the_users_files(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    out = tmp_path / "out"
    three = scene_file(str(src), lights=("key", "fill", "rim"), name="three")
    assert run(["render", three, "--out", out, *RENDER], capsys)[0] == 0
    assert {"key.exr", "fill.exr", "rim.exr", "preview.png", "manifest.json", OUTPUTS_MANIFEST} == _names(out)
    (out / "notes.txt").write_text("mine")
    # a second run with fewer lights removes the EXR it no longer writes, and nothing else
    two = scene_file(str(src), lights=("key", "fill"), name="two")
    assert run(["render", two, "--out", out, *RENDER], capsys)[0] == 0
    assert _names(out) == {"key.exr", "fill.exr", "preview.png", "manifest.json", "notes.txt",
                           OUTPUTS_MANIFEST}
    assert (out / "notes.txt").read_text() == "mine"
    record = json.loads((out / OUTPUTS_MANIFEST).read_text())
    assert record["format"] == "difftrans-outputs"
    assert set(record["runs"]["render"]["files"]) == {"key.exr", "fill.exr", "preview.png", "manifest.json"}
    # a file of an output's name that difftrans did not write (or that changed) is refused ...
    (out / "key.exr").write_bytes(b"the user's own key.exr")
    before = tree(tmp_path)
    refused(["render", two, "--out", out, *RENDER], capsys, "--out", "'key.exr'", "--overwrite")
    assert tree(tmp_path) == before
    # ... and replaced with --overwrite (which still deletes nothing)
    assert run(["render", two, "--out", out, *RENDER, "--overwrite"], capsys)[0] == 0
    img, _ = imageio.read_exr(str(out / "key.exr"))
    assert img.shape == (12, 12, 4) and (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("command", ["render", "fit", "gbuffer"])
def test_a_folder_not_made_by_difftrans_is_refused_before_the_work(command, tmp_path, capsys, no_work):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "heldout_ring0.png").write_bytes(b"a holiday photo")
    before = tree(tmp_path)
    err = refused([command, "skin_sphere", "--out", out, "--res", "12", "12"], capsys,
                  "--out", "did not write", "heldout_ring0.png", "--overwrite")
    assert "nothing is deleted" in err
    assert tree(tmp_path) == before


def _stub_outcome(heldout: tuple[str, ...], sc):
    """A FitOutcome-shaped object: just what write_outputs and the CLI's summary read."""
    rng = np.random.default_rng(0)
    n = len(heldout)
    imgs = rng.uniform(0.1, 0.5, (n, 12, 12, 3)).astype(np.float32)
    res = types.SimpleNamespace(losses=np.array([1.0, 0.5]), steps=2, diverged=False)
    fit = types.SimpleNamespace(heldout_images=imgs, result=res, heldout_mean={"delta_e00_mean": 1.0},
                                model=types.SimpleNamespace(name="wrap"))
    lam = types.SimpleNamespace(heldout_images=imgs * 0.9, result=res,
                                heldout_mean={"delta_e00_mean": 2.0})
    data = types.SimpleNamespace(heldout=heldout, refs=imgs * 1.1, weight=np.ones((12, 12), np.float32),
                                 floor={"delta_e00_mean": 0.1})
    return types.SimpleNamespace(scene=sc, data=data, fit=fit, lambert=lam, selection=None,
                                 config=types.SimpleNamespace(loss="log"), notes={})


def test_fit_removes_only_panels_its_previous_run_recorded(tmp_path, capsys, monkeypatch):
    """The fit itself is stubbed (its outcome too): this is about the files of write_outputs."""
    import difftrans.fit
    from difftrans.fit import report

    src = tmp_path / "src"
    src.mkdir()
    path = scene_file(str(src), lights=("key", "fill", "rim"))
    held = {"now": ("key", "fill")}
    monkeypatch.setattr(difftrans.fit, "fit_scene",
                        lambda sc, *a, **k: _stub_outcome(held["now"], sc))
    monkeypatch.setattr(report, "report_document", lambda o: {"model": "wrap"})
    monkeypatch.setattr(report, "_markdown", lambda doc, images: "# report\n" + "\n".join(images))
    monkeypatch.setattr(report, "params_document", lambda o: {"format": "stub"})
    out = tmp_path / "fit"
    args = ["fit", path, "--out", out, "--model", "wrap", "--res", "12", "12"]
    assert run(args, capsys)[0] == 0
    assert _names(out) == {"heldout_key.png", "heldout_fill.png", "loss_curve.png", "report.json",
                           "report.md", "params.json", OUTPUTS_MANIFEST}
    (out / "heldout_mine.png").write_bytes(b"the user's panel")
    (out / "heldout_rim.png").write_bytes(b"also the user's")  # not recorded: the user's
    held["now"] = ("key",)
    assert run(args, capsys)[0] == 2  # heldout_rim.png might be written by a fit of this scene
    (out / "heldout_rim.png").unlink()
    code, stdout, err = run(args, capsys)
    assert code == 0, err
    assert "heldout_fill.png" not in _names(out)  # the previous run's, no longer written
    assert (out / "heldout_mine.png").read_bytes() == b"the user's panel"
    assert (out / "report.md").read_text() == "# report\nheldout_key.png"
    assert not [n for n in _names(out) | _names(tmp_path) if n.startswith(".tmp-")]


def test_interrupted_run_leaves_whole_files_and_a_rerun_equals_a_clean_run(tmp_path, capsys,
                                                                         monkeypatch):
    """A disk-full failure half way through writing: exit 2 naming the file; every file left is
    whole; the rerun accepts the folder (the files were recorded as pending) and gives exactly
    the output of a clean run in a fresh cache, after refused runs in the same cache."""
    src = tmp_path / "src"
    src.mkdir()
    path = scene_file(str(src), lights=("key", "fill", "rim"))
    monkeypatch.setenv("DIFFTRANS_CACHE", str(tmp_path / "cache" / "a"))
    out = tmp_path / "out"
    # refused runs first: none may leave anything in the cache that a later run would serve
    refused(["render", path, "--out", out, "--seed", "-1", *RENDER], capsys, "--seed")
    refused(["render", path, "--out", src / "tiny.toml", *RENDER], capsys, "--out", "is a file")
    refused(["render", scene_file(str(src), lights=("key", "../x"), name="bad"), "--out", out,
             *RENDER], capsys, "lights[1].name")
    real = imageio.write_exr
    calls = []

    def full_disk(p, *a, **k):
        if p.startswith(str(out)):
            calls.append(p)
        if len(calls) == 2:
            raise OSError(28, "No space left on device", p)
        return real(p, *a, **k)

    monkeypatch.setattr(imageio, "write_exr", full_disk)
    refused(["render", path, "--out", out, *RENDER], capsys, "disk:", "fill.exr", "No space left on device",
            code=4)  # the machine, not the input
    monkeypatch.setattr(imageio, "write_exr", real)
    assert (out / "key.exr").is_file() and not (out / "fill.exr").exists()
    assert not [n for n in _names(out) if n.startswith(".tmp-")]
    assert run(["render", path, "--out", out, *RENDER], capsys)[0] == 0
    monkeypatch.setenv("DIFFTRANS_CACHE", str(tmp_path / "cache" / "b"))
    clean = tmp_path / "clean"
    assert run(["render", path, "--out", clean, *RENDER], capsys)[0] == 0
    for n in ("key", "fill", "rim"):
        a, _ = imageio.read_exr(str(out / f"{n}.exr"))
        b, _ = imageio.read_exr(str(clean / f"{n}.exr"))
        np.testing.assert_array_equal(a, b)


def test_gbuffer_writes_through_a_staging_folder(tmp_path, capsys):
    out = tmp_path / "gb"
    args = ["gbuffer", "skin_sphere", "--out", out, "--res", "12", "12", "--shadow-res", "64",
            "--uv-res", "32", "--lights", "1"]  # the passes' own CLI test's sizes: cached
    assert run(args, capsys)[0] == 0
    files = _names(out)
    assert {"gbuffer.json", "light0_depth.exr", "uv.png", OUTPUTS_MANIFEST} <= files
    assert set(json.loads((out / OUTPUTS_MANIFEST).read_text())["runs"]["gbuffer"]["files"]) == \
        files - {OUTPUTS_MANIFEST}
    assert _names(tmp_path) == {"gb"}  # the staging folder is gone
    assert run(args, capsys)[0] == 0  # its own folder: accepted again


def test_output_folder_record_is_not_trusted_blindly(tmp_path):
    """A hand-edited record naming a path outside, or a file changed since, is never removed."""
    out = tmp_path / "o"
    out.mkdir()
    (tmp_path / "victim.txt").write_text("keep")
    (out / "old.png").write_bytes(b"changed by the user")
    (out / OUTPUTS_MANIFEST).write_text(json.dumps({"format": "difftrans-outputs", "version": 1, "runs": {
        "fit": {"files": {"../victim.txt": None, "old.png": {"size": 1, "mtime_ns": 1}}}}}))
    folder = OutputFolder(str(out), "fit")
    folder.begin(["new.png"])
    (out / "new.png").write_bytes(b"x")
    assert folder.commit(["new.png"]) == []
    assert (tmp_path / "victim.txt").read_text() == "keep"
    assert (out / "old.png").read_bytes() == b"changed by the user"
    # --overwrite lets a run claim a user's file; a claimed file it then does not write stays
    (out / "b.png").write_bytes(b"the user's b")
    with pytest.raises(ValueError, match=r"^--out: .*'b\.png'.*--overwrite"):
        OutputFolder(str(out), "fit").check_names(["b.png"])
    folder = OutputFolder(str(out), "fit", overwrite=True)
    folder.begin(["new.png", "b.png"])
    assert folder.commit(["new.png"]) == []
    assert (out / "b.png").read_bytes() == b"the user's b"
    # the next run of the same command removes what this one wrote and it does not rewrite
    folder = OutputFolder(str(out), "fit")
    folder.begin(["other.png"])
    (out / "other.png").write_bytes(b"y")
    assert folder.commit(["other.png"]) == ["new.png"]
    assert _names(out) == {"old.png", "b.png", "other.png", OUTPUTS_MANIFEST}


# ---- 3. output paths and every argument checked before the work -------------------------------

@pytest.mark.parametrize("args,fields", [
    (["render", "skin_sphere", "--seed", "-1"], ("--seed", "0 to 4294967295")),
    (["render", "skin_sphere", "--seed", str(2**32)], ("--seed",)),
    (["render", "skin_sphere", "--spp", "0"], ("--spp",)),
    (["render", "skin_sphere", "--spp", str(2**21)], ("--spp", "1048576")),
    (["render", "skin_sphere", "--res", "0", "12"], ("--res",)),
    (["render", "skin_sphere", "--spp", "lots"], ("--spp", "auto")),
    (["render", "skin_sphere", "--target", "0"], ("--target", "> 0")),
    (["render", "skin_sphere", "--target", "nan"], ("--target",)),
    (["render", "skin_sphere", "--max-spp", "0"], ("--max-spp",)),
    (["study", "--quick", "--medium"], ("--medium", "--quick")),
    (["study", "--scene", "nowhere"], ("--scene", "nowhere", "torus")),
    (["study", "--family", "bssrdf"], ("--family", "bssrdf", "lut")),
    (["render", "skin_sphere", "--res", "8192", "8192"], ("--res", "pixels")),
    (["fit", "skin_sphere", "--lr", "nan"], ("--lr", "finite")),
    (["fit", "skin_sphere", "--lr", "-1"], ("--lr", "> 0")),
    (["fit", "skin_sphere", "--lr", "inf"], ("--lr",)),
    (["fit", "skin_sphere", "--steps", "0"], ("--steps",)),
    (["fit", "skin_sphere", "--score-spp", "1"], ("--score-spp",)),
    (["fit", "skin_sphere", "--optimizer", "sgd"], ("--optimizer", "adam")),
    (["fit", "skin_sphere", "--loss", "l7"], ("--loss",)),
    (["fit", "skin_sphere", "--seed", "-3"], ("--seed",)),
    (["fit", "skin_sphere", "--restarts", "-1"], ("--restarts",)),
    (["fit", "skin_sphere", "--model", "bssrdf"], ("--model", "bssrdf", "wrap")),
    (["fit", "skin_sphere", "--model", "depthmap", "-o", "ramp_size=abc"], ("--option ramp_size", "whole number")),
    (["fit", "skin_sphere", "--model", "depthmap", "-o", "ramp_size=2.5"], ("--option ramp_size",)),
    (["fit", "skin_sphere", "--model", "depthmap", "-o", "ramp_size=1000000000"], ("--option ramp_size",)),
    (["fit", "skin_sphere", "--model", "depthmap", "-o", "nonsense"], ("--option", "key=value")),
    (["fit", "skin_sphere", "-o", "ramp_size=8"], ("--option", "auto")),
    (["fit", "skin_sphere", "--shadow-res", "100000"], ("--shadow-res", "8192")),
    (["fit", "skin_sphere", "--supersample", "0"], ("--supersample",)),
    (["gbuffer", "skin_sphere", "--lights", "0"], ("--lights",)),
    (["gbuffer", "skin_sphere", "--uv-res", "3"], ("--uv-res",)),
    (["fit", "skin_sphere", "--shadow-res", "8192", "--uv-res", "8192"], ("--uv-res", "4096")),
    (["study", "--material", "bogus"], ("--material", "bogus", "skin1")),
    (["study", "--score-spp", "1"], ("--score-spp",)),
    (["study", "--workers", "-2"], ("--workers",)),
    (["study", "--only", "nonsense"], ("only", "nonsense")),
    (["bench", "--model", "bssrdf"], ("--model", "bssrdf")),
    (["demo", "--steps", "0"], ("--steps",)),
])
def test_bad_arguments_are_refused_before_any_work(args, fields, tmp_path, capsys, no_work):
    out = tmp_path / ("b.json" if args[0] == "bench" else "out")
    before = tree(tmp_path)
    refused([*args, "--out", out], capsys, *fields)
    assert tree(tmp_path) == before and not out.exists()


def test_study_material_is_checked_before_the_first_task(tmp_path, capsys, monkeypatch):
    from difftrans.study import runner

    monkeypatch.setattr(runner, "_execute", lambda *a, **k: (_ for _ in ()).throw(ZeroDivisionError()))
    refused(["study", "--quick", "--material", "skin1", "--material", "bogus", "--out",
             tmp_path / "s", "--workers", "0"], capsys, "--material", "'bogus'")
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("command", [["render", "skin_sphere"], ["fit", "skin_sphere"],
                                     ["gbuffer", "skin_sphere"], ["export", "PARAMS", "--format", "json"],
                                     ["study", "--quick"], ["demo"]])
def test_out_is_a_file_or_cannot_be_created(command, tmp_path, capsys, no_work):
    params = tmp_path / "params.json"
    params.write_text("{}")
    command = [str(params) if c == "PARAMS" else c for c in command]
    f = tmp_path / "a_file"
    f.write_text("keep")
    refused([*command, "--out", f], capsys, "--out", "is a file")
    refused([*command, "--out", f / "sub"], capsys, "--out", "is a file, not a folder")
    refused([*command, "--out", "/proc/difftrans-x"], capsys, "--out", "cannot create")
    assert f.read_text() == "keep"


def test_bench_output_paths_are_checked_first(tmp_path, capsys, monkeypatch):
    import difftrans.bench

    monkeypatch.setattr(difftrans.bench, "run_bench", lambda *a, **k: 1 / 0)
    (tmp_path / "d").mkdir()
    refused(["bench", "--quick", "--out", tmp_path / "d"], capsys, "--out", "is a folder")
    refused(["bench", "--quick", "--out", "/proc/x/b.json"], capsys, "--out", "cannot create")
    refused(["bench", "--quick", "--out", tmp_path / "b.json", "--md", "/proc/x/B.md"], capsys, "--md")


def test_bench_from_json_missing_or_not_a_result(tmp_path, capsys):
    md = tmp_path / "B.md"
    refused(["bench", "--from-json", tmp_path / "missing.json", "--md", md], capsys,
            "--from-json", "does not exist", "difftrans bench --out")
    (tmp_path / "noise.json").write_bytes(b"\x89PNG\x00\xff")
    refused(["bench", "--from-json", tmp_path / "noise.json", "--md", md], capsys, "--from-json")
    (tmp_path / "bad.json").write_text("{not json")
    refused(["bench", "--from-json", tmp_path / "bad.json", "--md", md], capsys, "--from-json", "JSON")
    (tmp_path / "other.json").write_text(json.dumps({"format": "difftrans-params"}))
    refused(["bench", "--from-json", tmp_path / "other.json", "--md", md], capsys,
            "--from-json", "not a difftrans bench result")
    (tmp_path / "part.json").write_text(json.dumps({"format": "difftrans-bench", "machine": {},
                                                   "config": {}, "models": {}, "glsl_status": {},
                                                   "created": "today"}))
    refused(["bench", "--from-json", tmp_path / "part.json", "--md", md], capsys,
            "--from-json", "rerun the benchmark")
    refused(["bench", "--from-json", tmp_path / "part.json"], capsys, "--from-json", "--md")
    assert not md.exists() and not (tmp_path / "benchmarks").exists()


@pytest.mark.parametrize("command", [["render", "skin_sphere"], ["fit", "skin_sphere"],
                                     ["gbuffer", "skin_sphere"], ["export", "PARAMS", "--format", "json"],
                                     ["study", "--quick"], ["bench", "--quick"], ["demo"]])
def test_cache_folder_that_is_a_file_fails_at_once(command, tmp_path, capsys, monkeypatch, no_work):
    params = tmp_path / "params.json"
    params.write_text("{}")
    command = [str(params) if c == "PARAMS" else c for c in command]
    f = tmp_path / "cachefile"
    f.write_text("keep")
    monkeypatch.setenv("DIFFTRANS_CACHE", str(f))
    out = tmp_path / ("b.json" if command[0] == "bench" else "out")
    refused([*command, "--out", out], capsys, "DIFFTRANS_CACHE", "is a file", "unset it", code=4)
    assert f.read_text() == "keep" and not out.exists()


@pytest.mark.parametrize("scene,model,fields", [
    ("skin_sphere", "fog", ("--model", "'fog'", "fog scenes", "object scene", "wrap")),
    ("fog_volume", "wrap", ("--model", "'wrap'", "object scenes", "fog scene", "fog")),
])
def test_model_for_the_other_scene_kind_is_refused(scene, model, fields, tmp_path, capsys, no_fit):
    refused(["fit", scene, "--model", model, "--res", "12", "12", "--out", tmp_path / "o"], capsys, *fields)
    assert not (tmp_path / "o").exists()


# ---- 4. no traceback for an input or environment problem ------------------------------------

OBJ_LINE = "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n"


@pytest.mark.parametrize("mesh,fields", [
    ("LINE", ("mesh.path", "no surface")),
    ("NOISE", ("mesh.path", "not a text .obj file")),
    ("BALL_TINY", ("mesh.scale", "0.001 mm")),
    ('shape = "sphere"\nradius = 1e-6', ("mesh.scale",)),
    ('path = "MISSING"', ("mesh.path",)),
    ('shape = "sphere"\nradius = 10.0\nsubdivisions = 2.5', ("subdivisions",)),
])
@pytest.mark.parametrize("command", ["render", "fit"])
def test_bad_meshes_are_one_line(mesh, fields, command, tmp_path, capsys, no_fit):
    if mesh == "LINE":
        (tmp_path / "line.obj").write_text(OBJ_LINE)
        mesh = f'path = "{tmp_path / "line.obj"}"'
    elif mesh == "NOISE":
        (tmp_path / "noise.obj").write_bytes(np.random.default_rng(7).bytes(4096))
        mesh = f'path = "{tmp_path / "noise.obj"}"'
    elif mesh == "BALL_TINY":
        import trimesh

        trimesh.creation.icosphere(subdivisions=1).export(tmp_path / "ball.ply")
        mesh = f'path = "{tmp_path / "ball.ply"}"\nscale = 1e-6'
    mesh = mesh.replace("MISSING", str(tmp_path / "none.ply"))
    path = scene_file(str(tmp_path), mesh=mesh)
    err = refused([command, path, "--out", tmp_path / "o", "--res", "12", "12"], capsys, *fields)
    assert "charset_normalizer" not in err
    assert not (tmp_path / "o").exists()


def test_missing_scene_file_and_unknown_preset(tmp_path, capsys):
    refused(["render", tmp_path / "none.toml", "--out", tmp_path / "o"], capsys, "scene:", "none.toml")
    refused(["fit", "skin_sphre", "--out", tmp_path / "o"], capsys, "scene:", "skin_sphere")
    refused(["export", tmp_path / "none.json", "--format", "glsl", "--out", tmp_path / "o"], capsys,
            "params:", "none.json")
    refused(["export", tmp_path / "none.json", "--format", "png", "--out", tmp_path / "o"], capsys,
            "--format", "glsl")
    assert not (tmp_path / "o").exists()


def test_oserror_on_a_path_is_one_line(tmp_path, capsys, monkeypatch):
    import difftrans.scene

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / "scene.toml"))

    monkeypatch.setattr(difftrans.scene, "load_scene", denied)
    refused(["render", "skin_sphere", "--out", tmp_path / "o"], capsys, "scene.toml", "Permission denied")


def test_unexpected_error_prints_the_log_path_and_exits_1(tmp_path, capsys, monkeypatch):
    import difftrans.scene

    monkeypatch.setenv("DIFFTRANS_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(difftrans.scene, "load_scene", lambda *a, **k: 1 / 0)
    code, _, err = run(["render", "skin_sphere", "--out", tmp_path / "o"], capsys)
    assert code == 1, err
    assert "Traceback" not in err and "unexpected ZeroDivisionError" in err
    logs = list((tmp_path / "cache" / "logs").glob("difftrans-error-*.log"))
    assert len(logs) == 1 and str(logs[0]) in err
    text = logs[0].read_text()
    assert "Traceback" in text and "ZeroDivisionError" in text and "render skin_sphere" in text
    # the cache folder itself unusable: the log goes to the temporary folder
    monkeypatch.setenv("DIFFTRANS_CACHE", str(tmp_path / "cache" / "logs" / logs[0].name / "x"))
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    path = cli._write_log(ZeroDivisionError("x"), ["fit"])
    assert path and path.startswith(str(tmp_path / "tmp"))


@pytest.mark.parametrize("raised", [ValueError("steps: an internal check"), KeyError("scene"),
                                    UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte")])
def test_internal_value_and_key_errors_are_bugs_not_input_errors(raised, tmp_path, capsys, monkeypatch):
    """Only an InputError is bad input: a plain ValueError or KeyError from inside (even one whose
    message looks like a field's) is a bug, exit 1 with the log."""
    import difftrans.scene

    def fail(*a, **k):
        raise raised

    monkeypatch.setenv("DIFFTRANS_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(difftrans.scene, "load_scene", fail)
    code, _, err = run(["render", "skin_sphere", "--out", tmp_path / "o"], capsys)
    assert code == 1 and f"unexpected {type(raised).__name__}" in err and "bug" in err, err
    assert list((tmp_path / "cache" / "logs").glob("difftrans-error-*.log"))


@pytest.mark.parametrize("raised,what", [(MemoryError(), "memory:"),
                                         (OSError(28, "No space left on device"), "disk:"),
                                         (ConnectionRefusedError(111, "Connection refused"), "Connection")])
def test_machine_problems_exit_4(raised, what, tmp_path, capsys, monkeypatch):
    import difftrans.scene

    def fail(*a, **k):
        raise raised

    monkeypatch.setattr(difftrans.scene, "load_scene", fail)
    refused(["render", "skin_sphere", "--out", tmp_path / "o"], capsys, what, code=4)


def test_unreachable_scheduler_is_the_environment_and_costs_seconds(tmp_path, capsys):
    import socket
    import time

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    out = tmp_path / "study"
    refused(["study", "--quick", "--scheduler", f"tcp://127.0.0.1:{port}", "--out", out], capsys,
            "scheduler", f"tcp://127.0.0.1:{port}", "dask scheduler", code=4)
    assert time.perf_counter() - t0 < 20 and not out.exists()
    refused(["study", "--quick", "--scheduler", "127.0.0.1:8786", "--out", out], capsys,
            "--scheduler", "tcp://HOST:PORT")
    refused(["study", "--quick", "--scheduler", "tcp://127.0.0.1:notaport", "--out", out], capsys,
            "--scheduler")
    assert not out.exists()


def test_unusable_mitsuba_variant_is_one_line(tmp_path):
    """In a fresh process (the variant is chosen once per process)."""
    env = {**os.environ, "DIFFTRANS_VARIANT": "no_such_rgb"}
    r = subprocess.run([sys.executable, "-m", "difftrans", "render", "skin_sphere", "--out",
                        str(tmp_path / "o"), "--res", "12", "12"], env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 4, r.stderr  # the environment, not the input
    assert r.stderr.startswith("error: DIFFTRANS_VARIANT: 'no_such_rgb' cannot be used")
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


# ---- 5. XLA's false cpu_aot_loader errors ----------------------------------------------------

XLA_SCRIPT = textwrap.dedent("""
    import sys
    from difftrans import _env
    _env.quiet_xla_logs()
    import jax, jax.numpy as jnp
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    @jax.jit
    def f(x):
        for i in range(8):
            x = jnp.sin(x) @ x + i
        return x
    print(float(f(jnp.ones((16, 16))).sum()))
    if len(sys.argv) > 2:
        raise RuntimeError("a real error")
""")


def test_xla_aot_loader_lines_are_silenced_and_real_errors_still_show(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("TF_CPP_MIN_LOG_LEVEL", "DIFFTRANS_JAX_CACHE", "JAX_COMPILATION_CACHE_DIR")}
    script = tmp_path / "xla.py"
    script.write_text(XLA_SCRIPT)
    cache = str(tmp_path / "jax")

    def go(*extra, **over):
        return subprocess.run([sys.executable, str(script), cache, *extra], env={**env, **over},
                              capture_output=True, text=True, timeout=120)

    cold = go()
    assert cold.returncode == 0, cold.stderr
    warm = go("fail")  # loads from the persistent cache
    assert "cpu_aot_loader" not in warm.stderr
    assert warm.returncode == 1 and "RuntimeError: a real error" in warm.stderr
    assert warm.stdout.strip() == cold.stdout.strip()
    from difftrans import _env

    if _env._has_avx512():  # where XLA's false alarm fires, the user's own setting shows it again
        loud = go(TF_CPP_MIN_LOG_LEVEL="0")
        assert "cpu_aot_loader" in loud.stderr and "prefer-no-gather" in loud.stderr
