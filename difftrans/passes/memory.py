"""How much memory a fit's passes and model evaluation take, estimated before anything is built.

The estimate is measured, not assumed: each coefficient below is the peak resident memory of real
``difftrans fit`` processes (``benchmarks/pass_memory.py``, rows in
``benchmarks/pass_memory.jsonl``: a 10 mm skin1 sphere, three lights, fresh cache) divided by the
size that grows it, rounded up. ``tests/passes/test_memory.py`` runs a small fit and checks that
the estimate is at least its measured peak. Conventions: bytes; each part of the estimate is named
by the field that grows it (``shadow_resolution``, ``uv_resolution``, ``resolution``,
``supersample``); a "sample" is one camera sub-sample (pixels × supersample²).

:func:`check_memory` refuses (naming the flag that costs most) when the estimate exceeds
:data:`MEMORY_SHARE` of the memory the machine has available now, so a run that would be killed by
the kernel (or get someone else's job killed) stops before it starts.
"""

from __future__ import annotations

import os

from ..errors import FieldError

__all__ = ["BASE_BYTES", "LIGHT_BUILD_TEXEL_BYTES", "LIGHT_TEXEL_BYTES", "UV_TEXEL_BYTES",
           "UV_MAP_TEXEL_BYTES", "PIXEL_LIGHT_BYTES", "SAMPLE_BYTES", "MEMORY_SHARE", "UV_USES",
           "estimate_memory", "available_memory", "check_memory"]

#: a fit process before its maps grow: Python, JAX, Mitsuba, the tiny probe's passes and fits
#: (measured 687 MiB at 64² maps, 16² px)
BASE_BYTES = 800 << 20
#: per light-map texel of the map being built (the ray casts, one light at a time; measured
#: 130 B at 2048², 220 B at 4096², from two and three lights) ...
LIGHT_BUILD_TEXEL_BYTES = 256
#: ... and per texel of every light's kept maps (measured 51 B at 2048², 41 B at 4096²)
LIGHT_TEXEL_BYTES = 64
#: per UV-map texel, per light, when the fitted model works in texture space (``uv`` pass: the
#: texture-space diffusion's blurred light maps and their gradients; measured 1692 and 1700 B
#: for ``tsd`` at 512² and 1024²)
UV_TEXEL_BYTES = 2048
#: per UV-map texel when only the maps are built (``difftrans gbuffer``: rasterised, written;
#: measured 276 and 279 B over 1024² at 2048² and 4096²)
UV_MAP_TEXEL_BYTES = 320
#: per pixel, per light: the references, the model's per-pixel terms and their gradients
#: (measured about 1230 B for ``wrap``, 2000 B for ``tsd``, at 256² and 128² px)
PIXEL_LIGHT_BYTES = 2560
#: per camera sub-sample (pixels × supersample²): the screen G-buffer (measured about 670 B)
SAMPLE_BYTES = 1024
#: how a run uses the texture-space maps: a model fitted on them (per light), the maps alone, none
UV_USES = ("model", "maps", "none")
#: the share of the available memory a run may plan to use
MEMORY_SHARE = 0.8


def estimate_memory(resolution: tuple[int, int], n_lights: int, supersample: int,
                    shadow_resolution: int, uv_resolution: int, *, uv: str = "model") -> dict:
    """Estimated peak bytes of a fit, by the field that grows it.

    Args:
        resolution: image (W, H), pixels.
        n_lights: lights with maps (every light of the scene).
        uv: one of :data:`UV_USES`: ``model`` when a fitted model reads the texture-space maps
            (``auto`` may), ``maps`` when they are only built, ``none``.

    Returns:
        {"base", "shadow_resolution", "uv_resolution", "resolution", "supersample", "total"},
        bytes (each part named by the field that grows it).
    """
    w, h = resolution
    parts = {"base": BASE_BYTES,
             "shadow_resolution": shadow_resolution**2 * (LIGHT_BUILD_TEXEL_BYTES
                                                          + n_lights * LIGHT_TEXEL_BYTES),
             "uv_resolution": uv_resolution**2 * {"model": n_lights * UV_TEXEL_BYTES,
                                                   "maps": UV_MAP_TEXEL_BYTES, "none": 0}[uv],
             "resolution": n_lights * w * h * PIXEL_LIGHT_BYTES,
             "supersample": w * h * supersample**2 * SAMPLE_BYTES}
    parts["total"] = sum(parts.values())
    return parts


def available_memory() -> int | None:
    """Bytes the machine can give a new process now (``MemAvailable``; the cgroup's limit when it
    is lower), or None where neither can be read."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                text = f.read().strip()
        except OSError:
            continue
        if text.isdigit():
            avail = min(avail, int(text))
    return avail


def check_memory(resolution: tuple[int, int], n_lights: int, supersample: int,
                 shadow_resolution: int, uv_resolution: int, *, uv: str = "model",
                 available: int | None = None) -> dict:
    """The estimate (:func:`estimate_memory`); FieldError naming the field that costs most when it
    exceeds :data:`MEMORY_SHARE` of ``available`` (default: :func:`available_memory`; no check
    where that is unknown)."""
    est = estimate_memory(resolution, n_lights, supersample, shadow_resolution, uv_resolution, uv=uv)
    available = available_memory() if available is None else available
    if available is not None and est["total"] > MEMORY_SHARE * available:
        grown = {k: v for k, v in est.items() if k not in ("base", "total")}
        field = max(grown, key=grown.get)
        w, h = resolution
        raise FieldError(field, (
            f"the fit would need about {est['total'] / 2**30:.1f} GiB ({n_lights} lights: "
            f"{shadow_resolution}² light maps {est['shadow_resolution'] / 2**30:.1f} GiB, "
            f"{uv_resolution}² UV maps {est['uv_resolution'] / 2**30:.1f} GiB, {w}x{h} px "
            f"{est['resolution'] / 2**30:.1f} GiB, × {supersample}² samples "
            f"{est['supersample'] / 2**30:.1f} GiB, and "
            f"{est['base'] / 2**30:.1f} GiB to start), above {MEMORY_SHARE:.0%} of the "
            f"{available / 2**30:.1f} GiB this machine has available; lower it (estimate "
            "measured in benchmarks/pass_memory.jsonl)."))
    return est
