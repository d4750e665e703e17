"""A content-addressed cache of rendered images and computed passes.

Keys are SHA-256 digests of a JSON description of *everything that changes the result* (scene
geometry hash, light, spp, seed, integrator, Mitsuba version and variant, difftrans's render
version). Entries are EXR files (images) or ``.npz`` archives (pass arrays) whose headers carry the
key; a read validates the key, the shape and that every value is finite, and deletes and reports
a miss for anything else (a truncated or foreign file is re-rendered, never returned). Writes are
atomic (temporary file + rename), so an interrupted render leaves no entry at all.

The cache lives in ``$DIFFTRANS_CACHE`` or ``~/.cache/difftrans``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Callable

import numpy as np

from . import imageio
from .errors import EnvironmentProblem

__all__ = ["cache_root", "make_key", "ImageCache", "ArrayCache"]

#: Bump when a change in difftrans alters rendered images or passes for the same inputs.
RENDER_VERSION = 2  # 2: ground truth as cached passes, per-medium integrator settings


_CHECKED: set[str] = set()  # cache roots found writable in this process


def cache_root() -> str:
    """The cache folder: ``$DIFFTRANS_CACHE`` or ``~/.cache/difftrans``, created on first use.

    Raises:
        EnvironmentProblem: the folder cannot be created or written (``DIFFTRANS_CACHE`` names a
            file, a folder inside a file, or a folder without write permission); the message
            names ``DIFFTRANS_CACHE`` and the fix.
    """
    env = os.environ.get("DIFFTRANS_CACHE")
    root = env or os.path.join(os.path.expanduser("~"), ".cache", "difftrans")
    if root in _CHECKED and os.path.isdir(root):
        return root
    source = f"DIFFTRANS_CACHE={env!r}" if env else f"the default cache folder {root!r}"
    fix = ("set DIFFTRANS_CACHE to a folder you can write (it is created if missing), e.g. "
           "`export DIFFTRANS_CACHE=$HOME/.cache/difftrans`, or unset it")
    if os.path.exists(root) and not os.path.isdir(root):
        raise EnvironmentProblem("DIFFTRANS_CACHE", f"{source} is a file, not a folder; {fix}.")
    try:
        os.makedirs(root, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".tmp-probe-", dir=root)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise EnvironmentProblem("DIFFTRANS_CACHE", f"{source} cannot be used as the cache folder "
                                 f"({exc.strerror or exc}); {fix}.") from None
    _CHECKED.add(root)
    return root


def make_key(**fields) -> str:
    """A stable digest of keyword fields (JSON with sorted keys)."""
    blob = json.dumps({"render_version": RENDER_VERSION, **fields}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


class ImageCache:
    """EXR images by key under ``<root>/<kind>/``."""

    def __init__(self, kind: str = "truth", root: str | None = None):
        self.dir = os.path.join(root or cache_root(), kind)
        os.makedirs(self.dir, exist_ok=True)

    def path(self, key: str) -> str:
        return os.path.join(self.dir, key[:2], f"{key}.exr")

    def get(self, key: str, shape: tuple[int, ...] | None = None) -> tuple[np.ndarray, dict] | None:
        """The cached image and its metadata, or None (a bad entry is removed)."""
        path = self.path(key)
        if not os.path.isfile(path):
            return None
        try:
            img, header = imageio.read_exr(path)
            if header.get("difftrans_key") != key:
                raise ValueError("key mismatch")
            if shape is not None and tuple(img.shape) != tuple(shape):
                raise ValueError(f"shape {img.shape} != {shape}")
            if not np.all(np.isfinite(img)):
                raise ValueError("non-finite values")
            meta = json.loads(header.get("difftrans_meta", "{}"))
        except Exception:  # any unreadable entry is a miss, and is removed
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
            return None
        return img, meta

    def put(self, key: str, image: np.ndarray, meta: dict | None = None) -> str:
        img = np.asarray(image, np.float32)
        if not np.all(np.isfinite(img)):
            raise ValueError("refusing to cache an image with non-finite values")
        return imageio.write_exr(self.path(key), img, {"difftrans_key": key,
                                                       "difftrans_meta": json.dumps(meta or {})})


class ArrayCache:
    """Dicts of NumPy arrays by key (``.npz``) under ``<root>/<kind>/``."""

    def __init__(self, kind: str = "passes", root: str | None = None):
        self.dir = os.path.join(root or cache_root(), kind)
        os.makedirs(self.dir, exist_ok=True)

    def path(self, key: str) -> str:
        return os.path.join(self.dir, key[:2], f"{key}.npz")

    def get(self, key: str, validate: Callable[[dict[str, np.ndarray]], None] | None = None
            ) -> dict[str, np.ndarray] | None:
        """The cached arrays, or None. A bad entry (unreadable, another key, or rejected by
        ``validate``, which raises ValueError/KeyError on a dict it does not accept) is removed."""
        path = self.path(key)
        if not os.path.isfile(path):
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["__key__"]) != key:
                    raise ValueError("key mismatch")
                out = {k: np.array(z[k]) for k in z.files if k != "__key__"}
            if validate is not None:
                validate(out)
        except (OSError, ValueError, KeyError, IndexError, TypeError, zipfile.BadZipFile, EOFError):
            self.discard(key)
            return None
        return out

    def discard(self, key: str) -> None:
        """Remove an entry (no error when absent)."""
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path(key))

    def put(self, key: str, arrays: dict[str, np.ndarray]) -> str:
        def w(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, __key__=np.array(key), **{k: np.asarray(v) for k, v in arrays.items()})
        return imageio.atomic_write(self.path(key), w, suffix=".npz")
