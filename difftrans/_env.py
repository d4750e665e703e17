"""Process environment: find an LLVM shared library for Dr.Jit and pick a Mitsuba variant.

Mitsuba 3's fast CPU variant ``llvm_ad_rgb`` JIT-compiles through an LLVM *shared library*
loaded at run time. It needs LLVM >= 17: Debian 12's default LLVM 14/15 crash inside kernels
with "Cannot select: fminimum". Dr.Jit reads ``DRJIT_LIBLLVM_PATH`` once, when Mitsuba is first
imported, so :func:`mitsuba` sets it before that import.

Variant order (override with ``DIFFTRANS_VARIANT``): ``cuda_ad_rgb`` when an NVIDIA driver is
present, then ``llvm_ad_rgb``, then ``scalar_rgb`` with a warning (correct but ~50x slower).
JAX and Mitsuba coexist in one process in either import order; nothing here imports JAX at
module level.

XLA log noise: with the persistent compilation cache on, XLA:CPU (jaxlib 0.10) logs two
error-level ``cpu_aot_loader.cc`` lines for every program it loads from the cache on an AVX-512
machine ("Target machine feature +prefer-no-gather is not supported on the host machine"). They
are false alarms: XLA adds the LLVM *tuning* flags ``+prefer-no-gather``/``+prefer-no-scatter``
when it compiles for AVX-512, and the loader then looks them up among the host's ISA features,
where they never are; the program loads and runs (openxla/xla issue 44565; later XLA skips
``prefer-*`` flags in that check). :func:`quiet_xla_logs` sets ``TF_CPP_MIN_LOG_LEVEL=3`` (XLA's
C++ log: fatal messages only) before jaxlib loads, only where the lines would appear (the cache on,
an AVX-512 host) and only when the user has not set the variable. Errors still reach the user:
XLA reports failures as Python exceptions, and fatal checks print at level 3. Set
``TF_CPP_MIN_LOG_LEVEL=0`` to see XLA's log in full.
"""

from __future__ import annotations

import glob
import os
import re
import sys
import warnings
from functools import lru_cache
from types import ModuleType

from .errors import EnvironmentProblem

__all__ = ["find_libllvm", "mitsuba", "variant", "LLVM_HELP", "enable_jax_compilation_cache",
           "quiet_xla_logs"]

MIN_LLVM = 17

LLVM_HELP = (
    "Mitsuba's llvm_ad_rgb variant needs an LLVM >= 17 shared library. "
    "On Debian/Ubuntu install it with `apt-get install libllvm19` (make demo / make test do this "
    "when run as root), or set DRJIT_LIBLLVM_PATH to an existing libLLVM-17+.so."
)

_SEARCH = (
    "/usr/lib/x86_64-linux-gnu/libLLVM-*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM-*.so*",
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.*",
    "/usr/lib/aarch64-linux-gnu/libLLVM.so.*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
    "/usr/local/opt/llvm/lib/libLLVM.dylib",
)


def _llvm_major(path: str) -> int | None:
    """LLVM major version encoded in a library path, e.g. libLLVM-19.so -> 19."""
    m = re.search(r"libLLVM[-.](?:so\.)?(\d+)", os.path.basename(path))
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def find_libllvm() -> str | None:
    """Path of the newest LLVM >= 17 shared library on this machine, or None.

    ``DRJIT_LIBLLVM_PATH`` wins when it names an existing file.
    """
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env and os.path.isfile(env):
        return env
    best: tuple[int, str] | None = None
    for pattern in _SEARCH:
        for path in glob.glob(pattern):
            major = _llvm_major(path)
            if major is None or major < MIN_LLVM or not os.path.isfile(path):
                continue
            if best is None or major > best[0]:
                best = (major, path)
    return best[1] if best else None


def _has_nvidia() -> bool:
    return os.path.exists("/proc/driver/nvidia/version") or bool(glob.glob("/dev/nvidia[0-9]*"))


@lru_cache(maxsize=1)
def mitsuba() -> ModuleType:
    """Import Mitsuba 3 with a working variant set and return the module.

    Raises:
        EnvironmentProblem: (a RuntimeError) when ``DIFFTRANS_VARIANT`` names a variant that
            cannot be set.
    """
    lib = find_libllvm()
    if lib and os.environ.get("DRJIT_LIBLLVM_PATH") != lib:
        # unset, or naming a file that does not exist (find_libllvm then searched): use ours
        os.environ["DRJIT_LIBLLVM_PATH"] = lib
    import mitsuba as mi  # noqa: PLC0415  (deliberately late: env var first)

    wanted = os.environ.get("DIFFTRANS_VARIANT")
    if wanted:
        try:
            mi.set_variant(wanted)
        except Exception as exc:  # mitsuba raises ImportError/AttributeError by variant
            raise EnvironmentProblem(
                "DIFFTRANS_VARIANT", f"{wanted!r} cannot be used: {exc}. "
                f"Available variants: {mi.variants()}. {LLVM_HELP if 'llvm' in wanted else ''}"
            ) from exc
        return mi
    candidates = (["cuda_ad_rgb"] if _has_nvidia() else []) + ["llvm_ad_rgb"]
    for name in candidates:
        if name == "llvm_ad_rgb" and lib is None:
            continue
        try:
            mi.set_variant(name)
            return mi
        except Exception:  # a variant whose backend cannot initialise
            continue
    warnings.warn(
        "difftrans: falling back to Mitsuba's scalar_rgb variant (slow). " + LLVM_HELP,
        RuntimeWarning,
        stacklevel=2,
    )
    mi.set_variant("scalar_rgb")
    return mi


def variant() -> str:
    """The Mitsuba variant in use (imports Mitsuba on first call)."""
    return mitsuba().variant()


def _has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " avx512f" in line for line in f)
    except OSError:
        return False


def quiet_xla_logs() -> bool:
    """Silence XLA's false ``cpu_aot_loader`` errors on cache loads (see the module docstring):
    set ``TF_CPP_MIN_LOG_LEVEL=3`` unless the user set it, the cache is off, the host has no
    AVX-512, or jaxlib is already loaded (too late: it reads the variable once). Returns whether
    the variable was set."""
    if ("TF_CPP_MIN_LOG_LEVEL" in os.environ or os.environ.get("DIFFTRANS_JAX_CACHE", "1") == "0"
            or "jaxlib" in sys.modules or not _has_avx512()):
        return False
    os.environ["TF_CPP_MIN_LOG_LEVEL"] = "3"
    return True


def enable_jax_compilation_cache() -> str | None:
    """Keep JAX's compiled programs on disk (``<cache>/jax``) so that fits of the same model and
    image size compile once per machine, not once per process. Off with DIFFTRANS_JAX_CACHE=0;
    an explicit JAX_COMPILATION_CACHE_DIR wins. Returns the folder used (None when off).

    Raises:
        EnvironmentProblem: the cache folder cannot be used (names ``DIFFTRANS_CACHE``; from
            :func:`difftrans.cache.cache_root`).
    """
    if os.environ.get("DIFFTRANS_JAX_CACHE", "1") == "0":
        return None
    quiet_xla_logs()
    import jax

    from .cache import cache_root

    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(cache_root(), "jax")
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return folder
