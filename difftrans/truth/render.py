"""Physically based ground truth: Mitsuba 3 volumetric path tracing, one image per light, rendered
as a sequence of independent passes and cached so that a longer render extends a shorter one.

Conventions: images ``[H, W, 3]`` float32 linear radiance (W·mm⁻²·sr⁻¹ with the scene's light
units), row 0 at the top; ``alpha`` ``[H, W]`` is the film's box-filtered coverage of any surface.
Rendering is linear in the lights, so each light is rendered (and cached) on its own and a scene
with several lights is the sum of its per-light images. A constant environment, when the scene has
one, is its own layer (``environment``).

Passes. A render of (scene, light, layer, seed) is the stream of passes k = 0, 1, 2, … of
``pass_spp`` samples per pixel each (default
:func:`~difftrans.truth.settings.default_pass_spp`: ≥ 2¹⁸ camera samples per pass, 32 spp at
96², so that Mitsuba's per-call cost stays negligible); pass k uses
Mitsuba seed :func:`pass_seed` (seed, k) (a pass larger than 2²² camera samples is split into
parts, each with its own seed). The image at N spp is the sample-weighted mean of passes
0 … ⌊N/pass_spp⌋ − 1 plus, when ``pass_spp`` does not divide N, a partial pass of the remaining
N mod pass_spp samples at index ⌊N/pass_spp⌋. Even and odd passes are two independent halves
(:func:`render_halves`) for debiased error estimates; :func:`render_progressive` extends them until
a caller's stopping rule is satisfied.

Cache. Each stream is one ``.npz`` entry (``<cache>/truth/``) holding checkpoints: for every
cached pass count n (every power of two reached, and every count asked for, down to 1/8 of the
stream's longest) the float64 sums of the even and of the odd pass images up to n, and the
cumulative render seconds. Asking for more passes starts from the largest checkpoint at or below
the count asked and renders only the rest; asking for fewer reuses the largest prefix checkpoint
below it. A render interrupted part-way keeps the power-of-two checkpoints it completed. The sums are accumulated in pass order in float64,
so the result does not depend on which checkpoints were cached. Partial passes are EXR entries of
their own. Keys include the scene and light hashes, layer, seed, pass size and the settings of
:func:`~difftrans.truth.settings.key_settings` (integrator with its per-medium RR depth, Mitsuba
variant and version). Entries are validated on read (key, shapes, finite values, increasing
counts); a bad one is removed and re-rendered. Writes are atomic.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .._env import mitsuba
from ..cache import ArrayCache, ImageCache, make_key
from ..errors import FieldError
from ..scene import Light, Scene
from . import mitsuba_scene as ms
from .settings import (
    MAX_SAMPLES_PER_RENDER,
    PASS_SPP,
    MediumError,
    MediumWarning,
    check_medium,
    default_pass_spp,
    key_settings,
    truth_settings,
)

__all__ = ["Truth", "Halves", "render_light", "render_truth", "render_environment", "render_key",
           "save_truth", "render_scene_image", "render_halves", "render_progressive", "pass_seed",
           "stream_key", "MediumWarning", "MediumError", "PASS_SPP", "safe_file_stem",
           "RENDER_CALLS"]

#: Kept for callers that read it: the most camera samples per ``mi.render`` call.
MAX_SAMPLES_PER_PASS = MAX_SAMPLES_PER_RENDER

_LAYERS = ("full", "no_volume", "environment")


@dataclass
class Truth:
    """Per-light ground-truth images of one view.

    Attributes:
        images: [L, H, W, 3] float32 linear radiance, one per light in ``lights``.
        alpha: [H, W] float32 coverage.
        lights: the light names, in order.
        spp, seed: samples per pixel and seed of every image.
        seconds: [L] render seconds spent by this call on each image (0 for cache hits).
        cached: [L] whether each image came entirely from the cache.
        layer: ``full`` or ``no_volume``.
        meta: ``settings`` (:func:`~difftrans.truth.settings.truth_settings`), ``pass_spp``,
            ``passes`` (whole passes per image), ``partial_spp`` (samples of the partial pass).
        settings: the same :func:`~difftrans.truth.settings.truth_settings` dict, for reports.
    """

    images: np.ndarray
    alpha: np.ndarray
    lights: tuple[str, ...]
    spp: int
    seed: int
    seconds: np.ndarray
    cached: np.ndarray
    layer: str = "full"
    meta: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)


@dataclass
class Halves:
    """Two independent half renders per light: ``a`` = mean of the even passes (0, 2, 4, …),
    ``b`` = mean of the odd passes, each of ``spp_half[i]`` samples per pixel.

    Attributes:
        a, b: [L, H, W, 3] float32 linear radiance.
        alpha: [H, W] float32 coverage (max over lights of each full image's coverage).
        lights: the light names, in order.
        spp: [L] int total samples per pixel per light (a and b together).
        passes: [L] int passes per light (even, half of them in each of a and b).
        pass_spp: samples per pixel of one pass.
        seed: the stream seed.
        seconds: [L] render seconds spent by this call per light (0 when all cached).
        cached_passes: [L] passes that came from the cache.
        stopped: [L] why each light stopped: ``"rule"`` (the stopping rule), ``"cap"`` (max_spp
            reached before the rule said stop) or ``"fixed"`` (:func:`render_halves`).
        layer: ``full`` or ``no_volume``.
        settings: :func:`~difftrans.truth.settings.truth_settings`.
    """

    a: np.ndarray
    b: np.ndarray
    alpha: np.ndarray
    lights: tuple[str, ...]
    spp: np.ndarray
    passes: np.ndarray
    pass_spp: int
    seed: int
    seconds: np.ndarray
    cached_passes: np.ndarray
    stopped: np.ndarray
    layer: str = "full"
    settings: dict = field(default_factory=dict)

    @property
    def full(self) -> np.ndarray:
        """[L, H, W, 3] the mean of both halves: the ground truth at ``spp``."""
        return 0.5 * (self.a + self.b)

    @property
    def spp_half(self) -> np.ndarray:
        """[L] samples per pixel of each half."""
        return self.spp // 2

    def light_index(self, name: str) -> int:
        return self.lights.index(name)


# ---- seeds, checks, keys ------------------------------------------------------------------

def pass_seed(seed: int, k: int, part: int = 0) -> int:
    """Mitsuba's 32-bit sampler seed of part ``part`` of pass ``k`` of the stream ``seed``
    (BLAKE2b of the three integers): distinct passes get unrelated seeds, any integer seed works."""
    h = hashlib.blake2b(f"difftrans-pass:{int(seed)}:{int(k)}:{int(part)}".encode(), digest_size=4)
    return int.from_bytes(h.digest(), "little")


def _check_spp(spp, name: str = "spp"):
    if isinstance(spp, bool) or not isinstance(spp, int | np.integer) or spp < 1:
        raise FieldError(name, f"samples per pixel must be a whole number >= 1, got {spp!r}.")


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise FieldError("seed", f"must be a whole number, got {seed!r}.")


def _check_layer(layer):
    if layer not in ("full", "no_volume"):
        raise FieldError("layer", f"use 'full' or 'no_volume', got {layer!r}.")


def _pass_size(scene: Scene, pass_spp) -> int:
    """``pass_spp`` checked, or the scene's :func:`default_pass_spp` when None."""
    if pass_spp is None:
        return default_pass_spp(scene)
    _check_spp(pass_spp, "pass_spp")
    return int(pass_spp)


def _medium_guard(scene: Scene, spp: int, layer: str) -> None:
    """Refuse (MediumError) or warn (MediumWarning) before anything is rendered."""
    if layer == "no_volume":
        return
    for msg in check_medium(scene, int(spp)):
        warnings.warn(msg, MediumWarning, stacklevel=3)


def stream_key(scene: Scene, light: Light | None, seed: int, layer: str,
               pass_spp: int | None = None) -> str:
    """Cache key of the pass stream of (scene, light, layer, seed, pass size, settings)."""
    return make_key(kind="truth-stream", scene=scene.hash(), light=light.hash() if light else None,
                    seed=int(seed), layer=layer, settings=key_settings(scene, pass_spp))


def render_key(scene: Scene, light: Light | None, spp: int, seed: int, layer: str,
               pass_spp: int | None = None) -> str:
    """A digest of everything that determines the image of a (light, spp, seed, layer) request."""
    return make_key(kind="truth-request", stream=stream_key(scene, light, seed, layer, pass_spp),
                    spp=int(spp))


def _partial_key(stream: str, index: int, spp: int) -> str:
    return make_key(kind="truth-partial", stream=stream, index=int(index), spp=int(spp))


def _caches(cache: ImageCache | None) -> tuple[ImageCache, ArrayCache]:
    """The image cache (partial passes) and, in the same folder, the array cache (streams)."""
    images = cache or ImageCache("truth")
    return images, ArrayCache(os.path.basename(images.dir), root=os.path.dirname(images.dir))


def _progress(total: int | None, desc: str):
    from tqdm.auto import tqdm
    return tqdm(total=total, desc=desc, disable=None, leave=False, unit="pass")


# ---- one Mitsuba scene, many passes -------------------------------------------------------

class _Renderer:
    """A loaded Mitsuba scene that renders passes of a stream (lazily loaded on first use)."""

    def __init__(self, scene: Scene, lights: Sequence[Light], *, environment: bool = False,
                 with_volume: bool = True, pass_spp: int | None = None):
        self.scene, self.lights = scene, list(lights)
        self.environment, self.with_volume = environment, with_volume
        self.pass_spp = default_pass_spp(scene) if pass_spp is None else int(pass_spp)
        self._m = None
        self.calls = 0

    def _load(self):
        if self._m is None:
            mi = mitsuba()
            d = ms.scene_dict(self.scene, self.lights, spp=self.pass_spp, seed=0,
                              environment=self.environment, with_volume=self.with_volume)
            self._m = mi.load_dict(d)
        return self._m

    def render_pass(self, seed: int, k: int, spp: int) -> tuple[np.ndarray, float]:
        """Pass ``k`` of stream ``seed`` with ``spp`` samples: ([H, W, 4] float64 mean, seconds)."""
        mi = mitsuba()
        import drjit as dr

        m = self._load()
        w, h = self.scene.resolution
        per_part = int(max(1, min(spp, MAX_SAMPLES_PER_RENDER // (w * h))))
        acc = np.zeros((h, w, 4), np.float64)
        t0 = time.perf_counter()
        left, part = spp, 0
        while left > 0:
            n = min(per_part, left)
            img = mi.render(m, spp=int(n), seed=pass_seed(seed, k, part))
            dr.sync_thread()
            acc += np.asarray(img, np.float64) * n
            left -= n
            part += 1
        _count_render(part)
        self.calls += part
        return acc / spp, time.perf_counter() - t0


#: Number of ``mi.render`` calls made by this process (for tests and benchmarks).
RENDER_CALLS = [0]


def _count_render(n: int) -> None:
    RENDER_CALLS[0] += n


# ---- streams of passes ---------------------------------------------------------------------

@dataclass
class _Sums:
    """Sums of the pass images (each a per-pass mean) of passes 0 … n − 1, split by parity."""

    n: int
    even: np.ndarray  # [H, W, 4] float64, passes 0, 2, 4, …
    odd: np.ndarray   # [H, W, 4] float64, passes 1, 3, 5, …
    seconds: float    # cumulative render seconds of these passes
    new_passes: int = 0
    new_seconds: float = 0.0


def _validator(h: int, w: int):
    def check(d: dict) -> None:
        counts, sums, secs = d["counts"], d["sums"], d["seconds"]
        if counts.ndim != 1 or counts.size == 0 or counts.dtype.kind not in "iu":
            raise ValueError("counts")
        if np.any(counts < 1) or np.any(np.diff(counts) <= 0):
            raise ValueError("counts must increase")
        if sums.shape != (counts.size, 2, h, w, 4) or sums.dtype != np.float64:
            raise ValueError(f"sums shape {sums.shape}")
        if secs.shape != counts.shape or not np.all(np.isfinite(secs)):
            raise ValueError("seconds")
        if not np.all(np.isfinite(sums)):
            raise ValueError("non-finite sums")
    return check


#: Checkpoints below 1/KEEP_FRACTION of a stream's longest are dropped (bounded storage: at most
#: ~4 float64 images per stream and parity, plus counts asked for); a shorter prefix is
#: re-rendered from the largest kept checkpoint below it, at most 1/8 of the longest's work.
KEEP_FRACTION = 8


def _is_checkpoint(n: int) -> bool:
    return n > 0 and (n & (n - 1)) == 0


class _Stream:
    """The cached pass stream of one (scene, light, layer, seed, pass size)."""

    def __init__(self, scene: Scene, light: Light | None, seed: int, layer: str, pass_spp: int,
                 cache: ArrayCache):
        self.scene, self.light, self.seed, self.layer, self.pass_spp = scene, light, seed, layer, pass_spp
        self.key = stream_key(scene, light, seed, layer, pass_spp)
        self.cache = cache
        w, h = scene.resolution
        self.shape = (h, w, 4)

    def _load(self) -> dict | None:
        h, w, _ = self.shape
        return self.cache.get(self.key, validate=_validator(h, w))

    def sums(self, n: int, renderer: _Renderer, progress=None) -> _Sums:
        """Sums of passes 0 … n − 1, from the cache where possible, rendering only the rest."""
        state = self._load()
        base = _Sums(0, np.zeros(self.shape), np.zeros(self.shape), 0.0)
        if state is not None:
            counts = state["counts"]
            j = int(np.searchsorted(counts, n, side="right")) - 1
            if j >= 0:
                base = _Sums(int(counts[j]), state["sums"][j, 0].copy(), state["sums"][j, 1].copy(),
                             float(state["seconds"][j]))
            if base.n == n:
                if progress is not None:
                    progress.update(n)
                return base
        if progress is not None and base.n:
            progress.update(base.n)
        even, odd, secs = base.even, base.odd, base.seconds
        new_secs = 0.0
        for k in range(base.n, n):
            img, s = renderer.render_pass(self.seed, k, self.pass_spp)
            if k % 2 == 0:
                even = even + img
            else:
                odd = odd + img
            secs += s
            new_secs += s
            if _is_checkpoint(k + 1) or k + 1 == n:
                # stored as reached, so an interrupted long render keeps its completed prefix
                self._store([(k + 1, even.copy(), odd.copy(), secs)])
            if progress is not None:
                progress.update(1)
        return _Sums(n, even, odd, secs, new_passes=n - base.n, new_seconds=new_secs)

    def _store(self, new: list[tuple[int, np.ndarray, np.ndarray, float]]) -> None:
        if not new:
            return
        state = self._load()  # re-read: another process may have added checkpoints meanwhile
        entries: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
        if state is not None:
            for c, sm, sc in zip(state["counts"], state["sums"], state["seconds"], strict=True):
                entries[int(c)] = (sm[0], sm[1], float(sc))
        for c, e, o, sc in new:
            entries.setdefault(c, (e, o, sc))
        top = max(entries)
        counts = np.array([c for c in sorted(entries) if c * KEEP_FRACTION >= top], np.int64)
        self.cache.put(self.key, {
            "counts": counts,
            "sums": np.stack([np.stack(entries[int(c)][:2]) for c in counts]).astype(np.float64),
            "seconds": np.array([entries[int(c)][2] for c in counts], np.float64),
        })

    def partial(self, index: int, spp: int, renderer: _Renderer, images: ImageCache,
                progress=None) -> tuple[np.ndarray, float, bool]:
        """The partial pass ``index`` of ``spp`` < pass_spp samples: ([H, W, 4], seconds, hit)."""
        key = _partial_key(self.key, index, spp)
        hit = images.get(key, shape=self.shape)
        if progress is not None:
            progress.update(1)
        if hit is not None:
            return hit[0].astype(np.float64), float(hit[1].get("seconds", 0.0)), True
        img, s = renderer.render_pass(self.seed, index, spp)
        images.put(key, img.astype(np.float32), {"seconds": s, "index": int(index), "spp": int(spp)})
        # the float32 round trip is what a later hit returns: use it now too (deterministic)
        return img.astype(np.float32).astype(np.float64), s, False


def _combine(sums: _Sums, pass_spp: int, partial: np.ndarray | None, partial_spp: int) -> np.ndarray:
    """The sample-weighted mean image [H, W, 4] float32 of whole passes plus a partial pass."""
    spp = sums.n * pass_spp + partial_spp
    acc = (sums.even + sums.odd) * pass_spp
    if partial is not None:
        acc = acc + partial * partial_spp
    return (acc / spp).astype(np.float32)


def _light_image(scene: Scene, light: Light | None, spp: int, seed: int, layer: str,
                 pass_spp: int, arrays: ArrayCache, images: ImageCache, renderer: _Renderer,
                 progress=None) -> tuple[np.ndarray, dict, float, bool]:
    """(RGBA [H, W, 4] float32, meta, seconds rendered now, all from cache?)."""
    q, r = divmod(int(spp), int(pass_spp))
    stream = _Stream(scene, light, seed, layer, pass_spp, arrays)
    h, w, _ = stream.shape
    sums = (stream.sums(q, renderer, progress) if q else
            _Sums(0, np.zeros((h, w, 4)), np.zeros((h, w, 4)), 0.0))
    part, part_secs, part_hit = None, 0.0, True
    if r:
        part, part_secs, part_hit = stream.partial(q, r, renderer, images, progress)
    img = _combine(sums, pass_spp, part, r)
    settings = key_settings(scene, pass_spp)
    meta = {"seconds": sums.seconds + part_secs, "spp": int(spp), "seed": int(seed),
            "light": light.to_dict() if light is not None else None, "scene": scene.hash(),
            "layer": layer, "variant": settings["variant"], "integrator": settings["integrator"],
            "pass_spp": int(pass_spp), "passes": q, "partial_spp": r}
    new_secs = sums.new_seconds + (0.0 if part_hit else part_secs)
    return img, meta, new_secs, sums.new_passes == 0 and part_hit


def _n_steps(spp: int, pass_spp: int) -> int:
    q, r = divmod(spp, pass_spp)
    return q + (1 if r else 0)


# ---- public API ----------------------------------------------------------------------------

def render_scene_image(scene: Scene, lights, spp: int, seed: int = 0, *, environment: bool = False,
                       with_volume: bool = True, progress=None,
                       pass_spp: int | None = None) -> tuple[np.ndarray, float]:
    """Render one RGBA image of the scene with the given lights (uncached), with the same passes
    and seeds as the cached renders (so one light's image equals :func:`render_light`'s).

    Returns:
        ([H, W, 4] float32 RGBA, render seconds).
    """
    _check_spp(spp)
    _check_seed(seed)
    pass_spp = _pass_size(scene, pass_spp)
    rend = _Renderer(scene, list(lights), environment=environment, with_volume=with_volume,
                     pass_spp=pass_spp)
    w, h = scene.resolution
    q, r = divmod(int(spp), int(pass_spp))
    even, odd = np.zeros((h, w, 4)), np.zeros((h, w, 4))
    secs = 0.0
    for k in range(q):
        img, s = rend.render_pass(seed, k, pass_spp)
        if k % 2 == 0:
            even = even + img
        else:
            odd = odd + img
        secs += s
        if progress is not None:
            progress.update(1)
    part = None
    if r:
        part, s = rend.render_pass(seed, q, r)
        part = part.astype(np.float32).astype(np.float64)
        secs += s
        if progress is not None:
            progress.update(1)
    return _combine(_Sums(q, even, odd, secs), pass_spp, part, r), secs


def render_light(scene: Scene, light: Light, spp: int, seed: int = 0, *, layer: str = "full",
                 cache: ImageCache | None = None, progress=None,
                 pass_spp: int | None = None) -> tuple[np.ndarray, dict, bool]:
    """One light's ground truth at ``spp``, extending or reusing cached passes.

    Args:
        layer: ``full`` (the scene as described) or ``no_volume`` (without the translucent object:
            the backdrop radiance L0 behind a fog volume).
        cache: where partial passes live (its folder also holds the pass streams); default the
            ``truth`` cache.
        pass_spp: samples per pass (streams of different pass sizes are independent).

    Returns:
        ([H, W, 4] RGBA float32, metadata with ``seconds`` (render seconds of the whole image,
        cached or not), ``spp``, ``seed``, ``integrator``, ``variant``, ``pass_spp``, ``passes``,
        ``partial_spp``; cache hit — nothing rendered?).

    Raises:
        ValueError: bad layer, spp, seed or pass_spp; MediumError for a medium Mitsuba cannot
            render (:func:`~difftrans.truth.settings.check_medium`).
    """
    _check_layer(layer)
    _check_spp(spp)
    _check_seed(seed)
    pass_spp = _pass_size(scene, pass_spp)
    _medium_guard(scene, spp, layer)
    images, arrays = _caches(cache)
    rend = _Renderer(scene, [light], with_volume=(layer == "full"), pass_spp=pass_spp)
    img, meta, _, hit = _light_image(scene, light, spp, seed, layer, pass_spp, arrays, images, rend,
                                     progress)
    return img, meta, hit


def render_truth(scene: Scene, lights=None, *, spp: int = 64, seed: int = 0, layer: str = "full",
                 cache: ImageCache | None = None, desc: str | None = None,
                 pass_spp: int | None = None) -> Truth:
    """Per-light ground truth for ``lights`` (names or :class:`Light`; default: all) at ``spp``.

    Built on the cached pass streams: a request reuses every cached pass of the same (light,
    seed) and renders only what is missing. Calls
    :func:`~difftrans.truth.settings.check_medium` first: doubtful media warn
    (:class:`MediumWarning`), impossible ones raise before anything is rendered.

    Raises:
        ValueError: bad spp, seed or layer, unknown light name (KeyError), a medium Mitsuba
            cannot render (MediumError).
    """
    _check_spp(spp)
    _check_seed(seed)
    _check_layer(layer)
    pass_spp = _pass_size(scene, pass_spp)
    lights = _resolve_lights(scene, lights)
    _medium_guard(scene, spp, layer)
    images_cache, arrays = _caches(cache)
    w, h = scene.resolution
    images = np.zeros((len(lights), h, w, 3), np.float32)
    alpha = np.zeros((h, w), np.float32)
    secs = np.zeros(len(lights))
    cached = np.zeros(len(lights), bool)
    with _progress(len(lights) * _n_steps(spp, pass_spp),
                   desc or f"render {scene.name} {spp} spp") as bar:
        for i, lt in enumerate(lights):
            rend = _Renderer(scene, [lt], with_volume=(layer == "full"), pass_spp=pass_spp)
            img, _, new_secs, hit = _light_image(scene, lt, spp, seed, layer, pass_spp, arrays,
                                                 images_cache, rend, bar)
            images[i] = img[..., :3]
            alpha = np.maximum(alpha, img[..., 3])
            secs[i] = new_secs
            cached[i] = hit
    settings = truth_settings(scene, pass_spp)
    q, r = divmod(spp, pass_spp)
    return Truth(images=images, alpha=alpha, lights=tuple(lt.name for lt in lights), spp=int(spp),
                 seed=int(seed), seconds=secs, cached=cached, layer=layer,
                 meta={"settings": settings, "pass_spp": int(pass_spp), "passes": q,
                       "partial_spp": r},
                 settings=settings)


def _resolve_lights(scene: Scene, lights) -> list[Light]:
    if lights is None:
        lights = scene.lights
    return [scene.light(lt) if isinstance(lt, str) else lt for lt in lights]


def _even_passes(spp: int, pass_spp: int) -> int:
    n = max(2, -(-int(spp) // int(pass_spp)))
    return n + (n % 2)


def _halves_state(scene, lights, sums: list[_Sums], pass_spp, seed, layer, secs, cached_passes,
                  stopped, alpha) -> Halves:
    w, h = scene.resolution
    a = np.zeros((len(lights), h, w, 3), np.float32)
    b = np.zeros_like(a)
    for i, s in enumerate(sums):
        ne, no = (s.n + 1) // 2, s.n // 2
        a[i] = (s.even[..., :3] / max(ne, 1)).astype(np.float32)
        b[i] = (s.odd[..., :3] / max(no, 1)).astype(np.float32)
    n = np.array([s.n for s in sums], np.int64)
    return Halves(a=a, b=b, alpha=alpha.copy(), lights=tuple(lt.name for lt in lights),
                  spp=n * pass_spp, passes=n, pass_spp=int(pass_spp), seed=int(seed),
                  seconds=np.asarray(secs, float).copy(), cached_passes=np.asarray(cached_passes).copy(),
                  stopped=np.asarray(stopped, dtype=object).copy(), layer=layer,
                  settings=truth_settings(scene, pass_spp))


def _alpha_of(s: _Sums) -> np.ndarray:
    return ((s.even[..., 3] + s.odd[..., 3]) / max(s.n, 1)).astype(np.float32)


def render_halves(scene: Scene, lights=None, *, spp: int, seed: int = 0, layer: str = "full",
                  cache: ImageCache | None = None, pass_spp: int | None = None,
                  desc: str | None = None) -> Halves:
    """Two independent halves per light at (at least) ``spp`` samples per pixel in total.

    The stream's first n passes are used, n = ⌈spp / pass_spp⌉ rounded up to an even number ≥ 2:
    ``a`` = mean of passes 0, 2, …, n − 2 and ``b`` = mean of passes 1, 3, …, n − 1 (independent
    seeds), so ``(a + b) / 2`` equals :func:`render_truth` at n · pass_spp spp and the same seed.
    ``Halves.spp`` reports the samples actually used (a multiple of 2 · pass_spp).

    Raises:
        ValueError: as :func:`render_truth`.
    """
    _check_spp(spp)
    _check_seed(seed)
    _check_layer(layer)
    pass_spp = _pass_size(scene, pass_spp)
    lights = _resolve_lights(scene, lights)
    n = _even_passes(spp, pass_spp)
    _medium_guard(scene, n * pass_spp, layer)
    images_cache, arrays = _caches(cache)
    w, h = scene.resolution
    sums, secs, cached_passes = [], [], []
    alpha = np.zeros((h, w), np.float32)
    with _progress(len(lights) * n, desc or f"render {scene.name} {n * pass_spp} spp (halves)") as bar:
        for lt in lights:
            rend = _Renderer(scene, [lt], with_volume=(layer == "full"), pass_spp=pass_spp)
            s = _Stream(scene, lt, seed, layer, pass_spp, arrays).sums(n, rend, bar)
            sums.append(s)
            secs.append(s.new_seconds)
            cached_passes.append(n - s.new_passes)
            alpha = np.maximum(alpha, _alpha_of(s))
    return _halves_state(scene, lights, sums, pass_spp, seed, layer, secs, cached_passes,
                         ["fixed"] * len(lights), alpha)


StopRule = Callable[[Halves], "bool | Sequence[bool] | np.ndarray"]


def render_progressive(scene: Scene, lights=None, *, stop: StopRule, max_spp: int,
                       min_spp: int | None = None, growth: float = 2.0, seed: int = 0,
                       layer: str = "full", cache: ImageCache | None = None,
                       pass_spp: int | None = None, desc: str | None = None) -> Halves:
    """Render two independent halves per light progressively until ``stop`` says so, or the cap.

    Rounds: every still-active light is extended to n_k passes (n_0 = ⌈min_spp / pass_spp⌉,
    n_{k+1} = ⌈growth · n_k⌉, each rounded up to an even number and clipped to the cap
    ⌈max_spp / pass_spp⌉ rounded up to even); then ``stop(h)`` is called with the current
    :class:`Halves` of *all* lights (lights already stopped keep their last state, ``h.spp``
    says per light). It returns True (stop every light), False (continue all), or one bool per
    light (True: that light stops; entries of stopped lights are ignored). A light still active
    after the round at the cap stops with reason ``"cap"``. Cached passes are reused, so
    re-running with the same rule costs only reads.

    Args:
        stop: the stopping rule, e.g. ``lambda h: ci_halfwidth(h.a, h.b) < 0.02``.
        max_spp: the cap, total samples per pixel per light (both halves).
        min_spp: samples per pixel of the first round (default 4 · pass_spp).
        pass_spp: samples per pass (default :func:`~difftrans.truth.settings.default_pass_spp`);
            rounds and halves are whole pass pairs.
        growth: factor between rounds (> 1).

    Returns:
        :class:`Halves` with ``spp``, ``passes`` and ``stopped`` per light.
    """
    _check_spp(max_spp, "max_spp")
    pass_spp = _pass_size(scene, pass_spp)
    if min_spp is None:
        min_spp = min(4 * pass_spp, max_spp)
    _check_spp(min_spp, "min_spp")
    _check_seed(seed)
    _check_layer(layer)
    if not callable(stop):
        raise FieldError("stop", f"must be a callable taking a Halves and returning bool(s), got {stop!r}.")
    if not (isinstance(growth, int | float) and math.isfinite(growth) and growth > 1):
        raise FieldError("growth", f"the factor between rounds must be a number > 1, got {growth!r}.")
    lights = _resolve_lights(scene, lights)
    n_cap = _even_passes(max_spp, pass_spp)
    n = min(_even_passes(min_spp, pass_spp), n_cap)
    _medium_guard(scene, n_cap * pass_spp, layer)
    images_cache, arrays = _caches(cache)
    w, h = scene.resolution
    L = len(lights)
    rends = [_Renderer(scene, [lt], with_volume=(layer == "full"), pass_spp=pass_spp) for lt in lights]
    streams = [_Stream(scene, lt, seed, layer, pass_spp, arrays) for lt in lights]
    zero = _Sums(0, np.zeros((h, w, 4)), np.zeros((h, w, 4)), 0.0)
    sums = [zero] * L
    secs = np.zeros(L)
    cached_passes = np.zeros(L, np.int64)
    stopped = np.array([""] * L, dtype=object)
    active = np.ones(L, bool)
    with _progress(None, desc or f"render {scene.name} progressive <= {n_cap * pass_spp} spp") as bar:
        while True:
            for i in np.flatnonzero(active):
                s = streams[i].sums(n, rends[i], bar)
                secs[i] += s.new_seconds
                cached_passes[i] += (n - sums[i].n) - s.new_passes
                sums[i] = s
            alpha = np.zeros((h, w), np.float32)
            for s in sums:
                alpha = np.maximum(alpha, _alpha_of(s))
            state = _halves_state(scene, lights, sums, pass_spp, seed, layer, secs, cached_passes,
                                  stopped, alpha)
            verdict = np.asarray(stop(state), dtype=bool)
            if verdict.ndim == 0:
                v = np.full(L, bool(verdict))
            elif verdict.shape == (L,):
                v = verdict
            else:
                raise FieldError("stop", f"must return a bool or {L} bools (one per light), got "
                                 f"shape {verdict.shape}.")
            newly = active & v
            stopped[newly] = "rule"
            active &= ~v
            if not active.any():
                break
            if n >= n_cap:
                stopped[active] = "cap"
                active[:] = False
                break
            nxt = int(math.ceil(n * growth))
            n = min(nxt + (nxt % 2), n_cap)
    return _halves_state(scene, lights, sums, pass_spp, seed, layer, secs, cached_passes, stopped,
                         alpha)


def render_environment(scene: Scene, *, spp: int = 64, seed: int = 0,
                       cache: ImageCache | None = None,
                       pass_spp: int | None = None) -> np.ndarray | None:
    """The constant-environment layer [H, W, 3] (None when the background is black)."""
    _check_spp(spp)
    _check_seed(seed)
    pass_spp = _pass_size(scene, pass_spp)
    if max(scene.background) <= 0:
        return None
    _medium_guard(scene, spp, "environment")
    images, arrays = _caches(cache)
    rend = _Renderer(scene, [], environment=True, pass_spp=pass_spp)
    img, _, _, _ = _light_image(scene, None, spp, seed, "environment", pass_spp, arrays, images, rend)
    return img[..., :3]


# ---- files ---------------------------------------------------------------------------------

_SAFE_STEM = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


def safe_file_stem(name: str, field_name: str) -> str:
    """``name`` if it is safe as a file name stem inside an output folder, else a FieldError
    naming ``field_name``.

    Safe: 1–100 characters from letters, digits, ``_``, ``-`` and ``.``, starting with a letter or
    digit, no ``..`` (so no path separators, no hidden files, nothing that leaves the folder).
    """
    if not isinstance(name, str) or not _SAFE_STEM.match(name) or ".." in name:
        suggestion = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).replace("..", "_").strip("._-")
        raise FieldError(
            field_name, f"{name!r} cannot be used as a file name; use 1-100 letters, digits, "
            f"'_', '-' or '.', starting with a letter or digit and without '..'"
            + (f", e.g. {suggestion[:100]!r}." if suggestion else "."))
    return name


def _inside(out: str, filename: str) -> str:
    path = os.path.join(out, filename)
    root = os.path.realpath(out)
    real = os.path.realpath(path)
    if os.path.commonpath([root, real]) != root or os.path.dirname(real) != root:
        raise FieldError("out", f"{path!r} resolves outside the output folder {out!r} (a symbolic "
                         "link?); remove it or choose another output folder.")
    return path


def save_truth(scene: Scene, truth: Truth, out: str) -> dict:
    """Write one EXR per light (``<light>.exr``, RGBA with the film's alpha), a tone-mapped PNG
    preview of every light side by side (``preview.png``, one fixed exposure) and ``manifest.json``.

    Every file lands directly in ``out``: light names must be safe file name stems
    (:func:`safe_file_stem`) and unique ignoring case; this is checked before anything is written.

    Returns:
        The manifest dict (with ``settings``: the integrator, RR depth, variant, Mitsuba version and
        pass size of the ground truth).

    Raises:
        ValueError: a light name that is not a safe, unique file name (names ``lights[i].name``).
    """
    from .. import imageio

    seen: dict[str, int] = {}
    for i, name in enumerate(truth.lights):
        safe_file_stem(name, f"lights[{i}].name")
        low = name.lower()
        if low in seen or low in ("manifest", "preview"):
            other = f"lights[{seen[low]}].name" if low in seen else "an output file"
            raise FieldError(f"lights[{i}].name", f"{name!r} clashes with {other} (file names are "
                             "compared ignoring case); give every light a distinct name.")
        seen[low] = i
    os.makedirs(out, exist_ok=True)
    files = []
    for name, img in zip(truth.lights, truth.images, strict=True):
        rgba = np.concatenate([img, truth.alpha[..., None]], axis=-1)
        path = imageio.write_exr(_inside(out, f"{name}.exr"), rgba,
                                 {"difftrans_scene": scene.hash(), "difftrans_light": name})
        files.append(os.path.basename(path))
    peak = float(np.percentile(truth.images[truth.images > 0], 99)) if np.any(truth.images > 0) else 1.0
    sheet = np.concatenate([imageio.tonemap(im, 1.0 / peak) for im in truth.images], axis=1)
    imageio.write_png(_inside(out, "preview.png"), sheet)
    settings = truth.settings or truth_settings(scene, truth.meta.get("pass_spp"))
    manifest = {
        "scene": scene.name, "scene_hash": scene.hash(), "spp": truth.spp, "seed": truth.seed,
        "resolution": list(scene.resolution), "lights": list(truth.lights), "files": files,
        "preview": "preview.png", "exposure": 1.0 / peak,
        "seconds": {n: float(s) for n, s in zip(truth.lights, truth.seconds, strict=True)},
        "cached": {n: bool(c) for n, c in zip(truth.lights, truth.cached, strict=True)},
        "integrator": settings["integrator"], "variant": settings["variant"],
        "mitsuba": settings["mitsuba"], "settings": settings,
    }
    for k in ("spp_per_light", "stopped", "noise_de"):  # an adaptive render (truth.adaptive)
        if k in truth.meta:
            manifest[k] = dict(zip(truth.lights, truth.meta[k], strict=True))
    if "target" in truth.meta:
        manifest["noise_target_de"] = truth.meta["target"]
    imageio.write_json(_inside(out, "manifest.json"), manifest)
    return manifest
