"""Every public module imports on its own, in any order (no circular-import traps), and
`import difftrans` stays light (neither JAX nor Mitsuba)."""

import subprocess
import sys

import pytest

MODULES = ["difftrans.render.constraints", "difftrans.render.model", "difftrans.render.numerics",
           "difftrans.fit", "difftrans.render", "difftrans.passes", "difftrans.paramsfile",
           "difftrans.study", "difftrans.export", "difftrans.metrics", "difftrans.estimate",
           "difftrans.cli", "difftrans.truth", "difftrans.scene", "difftrans.bench"]


@pytest.mark.parametrize("first", ["difftrans.render.constraints", "difftrans.render.model", "difftrans.study",
                                   "difftrans.passes", "difftrans.export"])
def test_module_imports_first(first):
    code = f"import {first}; " + "; ".join(f"import {m}" for m in MODULES)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]


def test_import_difftrans_is_light():
    r = subprocess.run([sys.executable, "-c", "import sys, difftrans; "
                        "print('jax' in sys.modules, 'mitsuba' in sys.modules)"],
                       capture_output=True, text=True)
    assert r.stdout.split() == ["False", "False"], r.stdout + r.stderr


@pytest.mark.parametrize("argv", [["--help"], ["fit", "--help"], ["study", "--help"], ["scenes"],
                                  ["render", "skin_sphere", "--out", "/proc/nope", "--spp", "0"]])
def test_help_listing_and_bad_flags_never_load_jax_or_mitsuba(argv):
    """Issue 28: help, the scene list and a refused flag answer without JAX or Mitsuba (seconds)."""
    code = ("import sys\nfrom difftrans import cli\ntry:\n    cli.main(sys.argv[1:])\n"
            "except SystemExit:\n    pass\n"
            "print('jax' in sys.modules, 'mitsuba' in sys.modules, file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True)
    assert r.stderr.split()[-2:] == ["False", "False"], r.stderr[-2000:]
