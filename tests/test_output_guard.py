"""Every command that writes guards the user's files (issue 30): ``study`` and ``bench`` use the
same output record as render/fit/gbuffer/export (:class:`difftrans.imageio.OutputFolder`, shared
with the user's other files), a file named like the record that is not one is refused, a copied
folder whose record came along is still recognised (SHA-256), names may be relative paths that
stay inside the folder, and staging folders live inside ``--out``.

Every case goes through ``difftrans.cli.main`` or the API on tiny inputs; nothing renders.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from difftrans.imageio import OUTPUTS_MANIFEST, OutputFolder
from tests.test_cli_hardening import refused, run, tree

ROOT = Path(__file__).resolve().parents[1]
BENCH_JSON = ROOT / "benchmarks" / "bench.json"


# ---- the record ---------------------------------------------------------------------------------

def test_a_users_file_named_like_the_record_is_refused_and_kept(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / OUTPUTS_MANIFEST).write_text('{"my": "settings"}')
    with pytest.raises(ValueError, match=rf"^--out: .*{OUTPUTS_MANIFEST}.*not a record.*--overwrite"):
        OutputFolder(str(out), "render")
    with pytest.raises(ValueError, match="not a record"):
        OutputFolder(str(out), "study", shared=True)
    assert json.loads((out / OUTPUTS_MANIFEST).read_text()) == {"my": "settings"}


def test_render_refuses_a_users_record_named_file_before_the_work(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / OUTPUTS_MANIFEST).write_text("the user's notes")
    before = tree(tmp_path)
    refused(["render", "skin_sphere", "--out", out, "--res", "12", "12", "--spp", "4"], capsys,
            "--out", OUTPUTS_MANIFEST, "--overwrite")
    assert tree(tmp_path) == before


def _write(folder: OutputFolder, names: list[str], payload: bytes = b"x") -> None:
    folder.begin(names)
    for n in names:
        Path(folder.path(n)).write_bytes(payload + n.encode())
    folder.commit(names)


def test_a_copied_folder_keeps_its_files_its_own_by_their_digest(tmp_path):
    src = tmp_path / "a"
    _write(OutputFolder(str(src), "fit"), ["one.png", "two.png"])
    dst = tmp_path / "b"
    shutil.copytree(src, dst, copy_function=shutil.copyfile)  # new modification times
    os.utime(dst / "one.png", ns=(1, 1))
    folder = OutputFolder(str(dst), "fit")  # not refused as "files difftrans did not write"
    assert folder.owned("one.png") and folder.owned("two.png")
    (dst / "two.png").write_bytes(b"xtwo.pnG")  # same size, other bytes: the user's now
    os.utime(dst / "two.png", ns=(2, 2))
    assert not OutputFolder(str(dst), "fit").owned("two.png")
    with pytest.raises(ValueError, match="'two.png'"):
        OutputFolder(str(dst), "fit").check_names(["two.png"])


@pytest.mark.parametrize("name", ["charts/../x.png", "/abs.png", "charts//a.png", "charts/.h.png",
                                  "a\\b/c.png", "charts/"])
def test_relative_output_paths_stay_inside(name, tmp_path):
    with pytest.raises(ValueError, match="cannot be used as a file name"):
        OutputFolder(str(tmp_path / "o"), "study", shared=True).check_names([name])


def test_a_file_in_the_way_of_a_subfolder_is_named(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "charts").write_text("a file")
    with pytest.raises(ValueError, match=r"charts.*in the way"):
        OutputFolder(str(out), "study", shared=True).check_names(["charts/claim.png"])
    link = tmp_path / "elsewhere"
    link.mkdir()
    (out / "charts").unlink()
    (out / "charts").symlink_to(link)
    with pytest.raises(ValueError, match="in the way"):
        OutputFolder(str(out), "study", shared=True).begin(["charts/claim.png"])
    assert list(link.iterdir()) == []


def test_two_commands_sharing_a_folder_keep_each_others_record(tmp_path):
    out = tmp_path / "o"
    a = OutputFolder(str(out), "bench", shared=True)
    b = OutputFolder(str(out), "bench-md", shared=True)
    _write(a, ["bench.json"])
    _write(b, ["B.md", "benchmarks/chart.png"])
    runs = json.loads((out / OUTPUTS_MANIFEST).read_text())["runs"]
    assert set(runs) == {"bench", "bench-md"}
    assert set(runs["bench-md"]["files"]) == {"B.md", "benchmarks/chart.png"}
    assert all(len(r["sha256"]) == 64 for r in runs["bench"]["files"].values())


def test_staging_is_inside_out_and_gone_after_an_error(tmp_path):
    out = tmp_path / "o"
    folder = OutputFolder(str(out), "gbuffer")
    with pytest.raises(ZeroDivisionError), folder.staging() as stage:
        assert Path(stage).parent == out and Path(stage).name.startswith(".tmp-")
        (Path(stage) / "a.exr").write_bytes(b"half")
        raise ZeroDivisionError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"] and list(out.iterdir()) == []


# ---- study --------------------------------------------------------------------------------------

def test_study_report_refuses_the_users_results_and_keeps_them(tmp_path, capsys):
    out = tmp_path / "exp"
    out.mkdir()
    (out / "RESULTS.md").write_text("my own results")
    (out / "results.csv").write_text("a,b\n1,2\n")
    (out / "analysis.ipynb").write_text("{}")
    before = tree(tmp_path)
    refused(["study", "--quick", "--report-only", "--out", out], capsys,
            "--out", "RESULTS.md", "results.csv", "--overwrite")
    assert tree(tmp_path) == before
    # --overwrite replaces the report's files and nothing else; the record then owns them
    code, _, err = run(["study", "--quick", "--report-only", "--out", out, "--overwrite"], capsys)
    assert code == 0, err
    assert (out / "analysis.ipynb").read_text() == "{}"
    assert (out / "RESULTS.md").read_text() != "my own results"
    record = json.loads((out / OUTPUTS_MANIFEST).read_text())["runs"]["study"]["files"]
    assert {"RESULTS.md", "results.csv", "results.parquet", "results.json"} <= set(record)
    assert all(n.startswith("charts/") for n in set(record) - {"RESULTS.md", "results.csv",
                                                                 "results.parquet", "results.json"})
    # its own files: a rerun needs no --overwrite, a notebook beside them never stops it
    code, _, err = run(["study", "--quick", "--report-only", "--out", out], capsys)
    assert code == 0, err


def test_study_chart_of_the_users_is_refused_before_any_task(tmp_path, capsys, monkeypatch):
    import difftrans.study.runner as runner

    monkeypatch.setattr(runner, "_execute", lambda *a, **k: 1 / 0)
    out = tmp_path / "exp"
    (out / "charts").mkdir(parents=True)
    (out / "charts" / "claim_look.png").write_bytes(b"my chart")
    before = tree(tmp_path)
    refused(["study", "--quick", "--out", out], capsys, "--out", "charts/claim_look.png")
    assert tree(tmp_path) == before


# ---- bench --------------------------------------------------------------------------------------

def test_bench_from_json_refuses_the_users_chart_and_document(tmp_path, capsys):
    d = tmp_path / "d"
    (d / "benchmarks").mkdir(parents=True)
    (d / "benchmarks" / "time_vs_resolution.png").write_bytes(b"my chart")
    before = tree(tmp_path)
    refused(["bench", "--from-json", BENCH_JSON, "--md", d / "BENCH.md"], capsys,
            "--md", "benchmarks/time_vs_resolution.png", "--overwrite")
    assert tree(tmp_path) == before
    (d / "benchmarks" / "time_vs_resolution.png").unlink()
    (d / "BENCH.md").write_text("my notes")
    refused(["bench", "--from-json", BENCH_JSON, "--md", d / "BENCH.md"], capsys, "--md", "BENCH.md")
    assert (d / "BENCH.md").read_text() == "my notes"
    code, _, err = run(["bench", "--from-json", BENCH_JSON, "--md", d / "BENCH.md", "--overwrite"],
                       capsys)
    assert code == 0, err
    assert (d / "BENCH.md").read_text().startswith("# Benchmarks")
    assert run(["bench", "--from-json", BENCH_JSON, "--md", d / "BENCH.md"], capsys)[0] == 0


def test_bench_out_refuses_a_users_file_before_measuring(tmp_path, capsys, monkeypatch):
    import difftrans.bench

    monkeypatch.setattr(difftrans.bench, "run_bench", lambda *a, **k: 1 / 0)
    (tmp_path / "bench.json").write_text('{"mine": 1}')
    before = tree(tmp_path)
    refused(["bench", "--quick", "--out", tmp_path / "bench.json"], capsys,
            "--out", "bench.json", "--overwrite")
    assert tree(tmp_path) == before


def test_the_committed_generated_documents_are_recognised_as_difftrans_own():
    """A fresh clone regenerates BENCHMARKS.md and the study's report without --overwrite: the
    committed records' digests match the committed files (new modification times)."""
    for folder, command, names in ((ROOT, "bench-md", ["BENCHMARKS.md", "benchmarks/time_vs_resolution.png"]),
                                   (ROOT / "experiments", "study", ["RESULTS.md", "results.csv"])):
        guard = OutputFolder(str(folder), command, shared=True)
        assert guard.check_names(names) == names


def test_a_missing_gl_driver_is_the_environment(monkeypatch):
    """No headless GL context: an EnvironmentProblem naming the driver (the CLI's exit 4), and
    ``gl_available`` says why instead of raising."""
    import moderngl

    from difftrans import cli
    from difftrans.errors import EnvironmentProblem
    from difftrans.export import gl

    def no_driver(**kw):
        raise RuntimeError("eglInitialize failed")

    monkeypatch.setattr(gl, "_CTX", None)
    monkeypatch.setattr(moderngl, "create_context", no_driver)
    with pytest.raises(EnvironmentProblem, match=r"^GL driver: .*eglInitialize failed.*libegl1") as err:
        gl.gl_context()
    assert cli._cause(err.value) == "environment"
    ok, why = gl.gl_available()
    assert not ok and "GL driver" in why
