"""Physically based ground truth: Mitsuba 3 volumetric path tracing, one image per light, cached.

Conventions: images ``[H, W, 3]`` float32 linear radiance (W·mm⁻²·sr⁻¹ with the scene's light
units), row 0 at the top; ``alpha`` ``[H, W]`` is the film's box-filtered coverage of any surface.
Rendering is linear in the lights, so each light is rendered (and cached) on its own and a scene
with several lights is the sum of its per-light images. A constant environment, when the scene has
one, is its own layer (``environment``).

Samples are split into passes of at most ``2**22`` camera samples (bounded memory, a progress bar
step per pass); pass ``i`` uses seed ``seed * 1_000_003 + i``, so a render is reproducible from
(scene, light, spp, seed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .._env import mitsuba
from ..cache import ImageCache, make_key
from ..scene import Light, Scene
from . import mitsuba_scene as ms

__all__ = ["Truth", "render_light", "render_truth", "render_environment", "render_key", "save_truth",
           "render_scene_image"]

MAX_SAMPLES_PER_PASS = 2**22


@dataclass
class Truth:
    """Per-light ground-truth images of one view.

    Attributes:
        images: [L, H, W, 3] float32 linear radiance, one per light in ``lights``.
        alpha: [H, W] float32 coverage.
        lights: the light names, in order.
        spp, seed: samples per pixel and seed of every image.
        seconds: [L] render time of each image (0 for cache hits).
        cached: [L] whether each image came from the cache.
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


def _progress(total: int, desc: str):
    from tqdm.auto import tqdm
    return tqdm(total=total, desc=desc, disable=None, leave=False, unit="pass")


def render_key(scene: Scene, light: Light | None, spp: int, seed: int, layer: str) -> str:
    mi = mitsuba()
    return make_key(kind="truth", scene=scene.hash(), light=light.hash() if light else None,
                    spp=int(spp), seed=int(seed), layer=layer, integrator=ms.INTEGRATOR,
                    mitsuba=mi.__version__, variant=mi.variant())


def _check_spp(spp):
    if isinstance(spp, bool) or not isinstance(spp, int | np.integer) or spp < 1:
        raise ValueError(f"spp: samples per pixel must be a whole number >= 1, got {spp!r}.")


def render_scene_image(scene: Scene, lights, spp: int, seed: int = 0, *, environment: bool = False,
                       with_volume: bool = True, progress=None) -> tuple[np.ndarray, float]:
    """Render one RGBA image of the scene with the given lights (uncached).

    Returns:
        ([H, W, 4] float32 RGBA, seconds).
    """
    mi = mitsuba()
    import drjit as dr

    _check_spp(spp)
    w, h = scene.resolution
    per_pass = int(max(1, min(spp, MAX_SAMPLES_PER_PASS // (w * h))))
    passes = []
    left = spp
    while left > 0:
        passes.append(min(per_pass, left))
        left -= passes[-1]
    d = ms.scene_dict(scene, list(lights), spp=per_pass, seed=seed, environment=environment,
                      with_volume=with_volume)
    mscene = mi.load_dict(d)
    acc = np.zeros((h, w, 4), np.float64)
    t0 = time.perf_counter()
    for i, n in enumerate(passes):
        # Mitsuba seeds are 32-bit; small seeds keep their historical values
        img = mi.render(mscene, spp=int(n), seed=(int(seed) * 1_000_003 + i) % 2**32)
        dr.sync_thread()
        acc += np.asarray(img, np.float64) * n
        if progress is not None:
            progress.update(1)
    seconds = time.perf_counter() - t0
    return (acc / spp).astype(np.float32), seconds


def _n_passes(scene: Scene, spp: int) -> int:
    w, h = scene.resolution
    per_pass = int(max(1, min(spp, MAX_SAMPLES_PER_PASS // (w * h))))
    return -(-spp // per_pass)


def render_light(scene: Scene, light: Light, spp: int, seed: int = 0, *, layer: str = "full",
                 cache: ImageCache | None = None, progress=None) -> tuple[np.ndarray, dict, bool]:
    """One light's ground truth, from the cache when present.

    Args:
        layer: ``full`` (the scene as described) or ``no_volume`` (without the translucent object:
            the backdrop radiance L0 behind a fog volume).

    Returns:
        ([H, W, 4] RGBA float32, metadata with ``seconds``, cache hit?).
    """
    if layer not in ("full", "no_volume"):
        raise ValueError(f"layer: use 'full' or 'no_volume', got {layer!r}.")
    _check_spp(spp)
    cache = cache or ImageCache("truth")
    key = render_key(scene, light, spp, seed, layer)
    w, h = scene.resolution
    hit = cache.get(key, shape=(h, w, 4))
    if hit is not None:
        if progress is not None:
            progress.update(_n_passes(scene, spp))
        return hit[0], hit[1], True
    img, seconds = render_scene_image(scene, [light], spp, seed, with_volume=(layer == "full"),
                                      progress=progress)
    meta = {"seconds": seconds, "spp": int(spp), "seed": int(seed), "light": light.to_dict(),
            "scene": scene.hash(), "layer": layer, "variant": mitsuba().variant()}
    cache.put(key, img, meta)
    return img, meta, False


def render_truth(scene: Scene, lights=None, *, spp: int = 64, seed: int = 0, layer: str = "full",
                 cache: ImageCache | None = None, desc: str | None = None) -> Truth:
    """Per-light ground truth for ``lights`` (names or :class:`Light`; default: all).

    Raises:
        ValueError: bad spp, unknown light name.
    """
    _check_spp(spp)
    if lights is None:
        lights = scene.lights
    lights = [scene.light(lt) if isinstance(lt, str) else lt for lt in lights]
    w, h = scene.resolution
    images = np.zeros((len(lights), h, w, 3), np.float32)
    alpha = np.zeros((h, w), np.float32)
    secs = np.zeros(len(lights))
    cached = np.zeros(len(lights), bool)
    with _progress(len(lights) * _n_passes(scene, spp),
                   desc or f"render {scene.name} {spp} spp") as bar:
        for i, lt in enumerate(lights):
            img, meta, hit = render_light(scene, lt, spp, seed, layer=layer, cache=cache, progress=bar)
            images[i] = img[..., :3]
            alpha = np.maximum(alpha, img[..., 3])
            secs[i] = 0.0 if hit else meta["seconds"]
            cached[i] = hit
    return Truth(images=images, alpha=alpha, lights=tuple(lt.name for lt in lights), spp=int(spp),
                 seed=int(seed), seconds=secs, cached=cached, layer=layer)


def render_environment(scene: Scene, *, spp: int = 64, seed: int = 0,
                       cache: ImageCache | None = None) -> np.ndarray | None:
    """The constant-environment layer [H, W, 3] (None when the background is black)."""
    if max(scene.background) <= 0:
        return None
    cache = cache or ImageCache("truth")
    key = render_key(scene, None, spp, seed, "environment") + "env"
    w, h = scene.resolution
    hit = cache.get(key, shape=(h, w, 4))
    if hit is not None:
        return hit[0][..., :3]
    img, seconds = render_scene_image(scene, [], spp, seed, environment=True)
    cache.put(key, img, {"seconds": seconds, "spp": spp, "seed": seed, "layer": "environment"})
    return img[..., :3]


def save_truth(scene: Scene, truth: Truth, out: str) -> dict:
    """Write one EXR per light (``<light>.exr``, RGBA with the film's alpha), a tone-mapped PNG
    preview of every light side by side (``preview.png``, one fixed exposure) and ``manifest.json``.

    Returns:
        The manifest dict.
    """
    import os

    from .. import imageio

    os.makedirs(out, exist_ok=True)
    files = []
    for name, img in zip(truth.lights, truth.images, strict=True):
        rgba = np.concatenate([img, truth.alpha[..., None]], axis=-1)
        path = imageio.write_exr(os.path.join(out, f"{name}.exr"), rgba,
                                 {"difftrans_scene": scene.hash(), "difftrans_light": name})
        files.append(os.path.basename(path))
    peak = float(np.percentile(truth.images[truth.images > 0], 99)) if np.any(truth.images > 0) else 1.0
    sheet = np.concatenate([imageio.tonemap(im, 1.0 / peak) for im in truth.images], axis=1)
    imageio.write_png(os.path.join(out, "preview.png"), sheet)
    manifest = {
        "scene": scene.name, "scene_hash": scene.hash(), "spp": truth.spp, "seed": truth.seed,
        "resolution": list(scene.resolution), "lights": list(truth.lights), "files": files,
        "preview": "preview.png", "exposure": 1.0 / peak,
        "seconds": {n: float(s) for n, s in zip(truth.lights, truth.seconds, strict=True)},
        "cached": {n: bool(c) for n, c in zip(truth.lights, truth.cached, strict=True)},
        "integrator": ms.INTEGRATOR, "variant": mitsuba().variant(), "mitsuba": mitsuba().__version__,
    }
    imageio.write_json(os.path.join(out, "manifest.json"), manifest)
    return manifest
