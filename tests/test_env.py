"""Process environment: LLVM discovery for Dr.Jit, the Mitsuba variant, and JAX + Mitsuba in one
process in either import order."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from difftrans import _env


def test_find_libllvm_finds_llvm_17_or_newer(monkeypatch):
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    path = _env.find_libllvm()
    assert path is not None, _env.LLVM_HELP
    assert os.path.isfile(path)
    major = _env._llvm_major(path)
    assert major is not None and major >= _env.MIN_LLVM
    # this machine has libLLVM-19 (and older 14/15 that must not be picked)
    assert major == 19


@pytest.mark.parametrize("path,major", [
    ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so", 19),
    ("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1", 19),
    ("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1", 15),
    ("/usr/lib/llvm-18/lib/libLLVM.so", 18),
    ("/usr/lib/llvm-17/lib/libLLVM-17.so", 17),
    ("/opt/homebrew/opt/llvm/lib/libLLVM.dylib", None),
])
def test_llvm_major_from_path(path, major):
    assert _env._llvm_major(path) == major


def test_env_override_and_fallback(monkeypatch, tmp_path):
    fake = tmp_path / "libLLVM-99.so"
    fake.write_bytes(b"")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(fake))
    assert _env.find_libllvm() == str(fake)  # an existing file named by the user wins
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "missing.so"))
    assert _env._llvm_major(_env.find_libllvm()) >= 17  # a missing one is ignored


def test_old_llvm_only_gives_none(monkeypatch, tmp_path):
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    for name in ("libLLVM-14.so", "libLLVM-15.so.1", "libLLVM.so.16.0"):
        (tmp_path / name).write_bytes(b"")
    monkeypatch.setattr(_env, "_SEARCH", (str(tmp_path / "libLLVM*"),))
    assert _env.find_libllvm() is None
    (tmp_path / "libLLVM-18.so").write_bytes(b"")
    (tmp_path / "libLLVM-17.so").write_bytes(b"")
    assert _env.find_libllvm() == str(tmp_path / "libLLVM-18.so")  # the newest


def test_variant_in_this_process():
    # no NVIDIA driver here: the LLVM variant (never the slow scalar fallback)
    assert _env.variant() == ("cuda_ad_rgb" if _env._has_nvidia() else "llvm_ad_rgb")


JAX_OP = """
import jax, jax.numpy as jnp
f = jax.jit(lambda x: jnp.sum(jnp.sqrt(x) * jnp.minimum(x, 2.0)))
jax_value = float(f(jnp.arange(1.0, 5.0)))
"""

MITSUBA_RENDER = """
from difftrans._env import mitsuba, find_libllvm
import numpy as np
mi = mitsuba()
img = np.asarray(mi.render(mi.load_dict({
    "type": "scene", "integrator": {"type": "path"},
    "sensor": {"type": "perspective", "fov": 40,
               "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
               "film": {"type": "hdrfilm", "width": 8, "height": 8}},
    "ball": {"type": "sphere", "bsdf": {"type": "diffuse"}},
    "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
}), spp=4))
# and a difftrans volumetric render of a tiny scene
from difftrans.scene import scene_from_dict
from difftrans.truth.render import render_scene_image
sc = scene_from_dict({"mesh": {"shape": "sphere", "radius": 10.0, "subdivisions": 1},
                      "camera": {"resolution": [6, 6]}, "lights": [{"position": [0, 0, 90], "intensity": 1e4}]})
vol, _ = render_scene_image(sc, sc.lights, 4)
mitsuba_ok = bool(np.isfinite(img).all() and img.mean() > 0.1 and vol[..., :3].max() > 0)
variant = mi.variant()
llvm = os.environ.get("DRJIT_LIBLLVM_PATH") == find_libllvm()
"""


def _run(script: str, tmp_path, llvm_env: str | None = None) -> dict:
    env = dict(os.environ)
    env.pop("DRJIT_LIBLLVM_PATH", None)  # exercise the discovery
    if llvm_env is not None:
        env["DRJIT_LIBLLVM_PATH"] = llvm_env
    env["JAX_PLATFORMS"] = "cpu"
    env["DIFFTRANS_CACHE"] = str(tmp_path / "cache")
    code = "import os, json\n" + textwrap.dedent(script) + (
        "\nprint('RESULT=' + json.dumps({'jax': jax_value, 'mitsuba': mitsuba_ok, "
        "'variant': variant, 'llvm': llvm}))\n")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT=")][-1]
    return json.loads(line[len("RESULT="):])


def _expected_jax():
    import numpy as np

    x = np.arange(1.0, 5.0)
    return float(np.sum(np.sqrt(x) * np.minimum(x, 2.0)))


def test_jax_then_mitsuba_in_one_process(tmp_path):
    r = _run(JAX_OP + MITSUBA_RENDER + "jax_value = float(f(jnp.arange(1.0, 5.0)))\n", tmp_path)
    assert r["mitsuba"] and r["llvm"] and r["variant"] == "llvm_ad_rgb"
    assert r["jax"] == pytest.approx(_expected_jax(), rel=1e-6)


def test_mitsuba_then_jax_in_one_process(tmp_path):
    bad_variant = """
os.environ["DIFFTRANS_VARIANT"] = "no_such_variant"
try:
    mitsuba.__wrapped__()
    raise SystemExit("a bad DIFFTRANS_VARIANT must raise")
except RuntimeError as exc:
    assert "DIFFTRANS_VARIANT" in str(exc) and "no_such_variant" in str(exc)
"""
    # a DRJIT_LIBLLVM_PATH naming a missing file is replaced by the discovered library (else the
    # LLVM backend fails to start and Mitsuba silently drops to the slow scalar variant)
    r = _run(MITSUBA_RENDER + JAX_OP + bad_variant, tmp_path,
             llvm_env=str(tmp_path / "gone" / "libLLVM-19.so"))
    assert r["mitsuba"] and r["llvm"] and r["variant"] == "llvm_ad_rgb"
    assert r["jax"] == pytest.approx(_expected_jax(), rel=1e-6)
