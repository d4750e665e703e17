"""Image files: float EXR (OpenEXR 3.x), tone-mapped PNG previews, atomic writes.

Conventions: images are NumPy ``[H, W, C]`` float32, linear radiance, row 0 at the top (Mitsuba's
film convention). Every writer goes through :func:`atomic_write` (temporary file in the target
folder, then ``os.replace``), so a crash never leaves a half-written file under the final name.

Output folders (``--out``): every file a command writes is named by :func:`output_path`, which
refuses a name that is not a plain file name (no separators, no ``..``, no leading ``.`` or
``-``), so nothing lands outside the folder. :class:`OutputFolder` checks the folder before any
work (not a file, writable, not someone else's) and keeps ``difftrans-outputs.json`` in it: the
files each command wrote there, with their size and modification time. A later run replaces or
removes only files so recorded and unchanged since; a folder holding other files is refused
unless ``overwrite`` (``--overwrite``), and even then nothing but the files of the names it
writes is touched.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from .errors import FieldError

__all__ = ["atomic_write", "write_exr", "read_exr", "write_png", "tonemap", "write_json",
           "srgb_encode", "false_colour", "check_output_name", "output_path", "check_output_folder",
           "check_output_file", "check_output_relpath", "OutputFolder", "OUTPUTS_MANIFEST"]


def atomic_write(path: str, writer: Callable[[str], None], suffix: str | None = None) -> str:
    """Call ``writer(tmp_path)`` then rename ``tmp_path`` to ``path``; remove it on failure."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    suffix = suffix if suffix is not None else os.path.splitext(path)[1]
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=suffix, dir=folder)
    os.close(fd)
    # mkstemp creates 0600 files; give the final file the usual permissions (0666 minus umask)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        writer(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def write_json(path: str, obj) -> str:
    def w(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2, sort_keys=False, default=_json_default)
            f.write("\n")
    return atomic_write(path, w)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_exr(path: str, image: np.ndarray, attributes: dict[str, str] | None = None) -> str:
    """Write ``[H, W]``, ``[H, W, 1|3|4]`` float32 as an EXR (ZIP compressed), atomically.

    Args:
        attributes: extra string header attributes (e.g. a cache key), read back by :func:`read_exr`.
    """
    import OpenEXR

    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise FieldError("write_exr", f"expected [H, W, 1..4], got shape {img.shape}.")
    names = {1: "Y", 2: "YA", 3: "RGB", 4: "RGBA"}[img.shape[2]]
    channels = {n: np.ascontiguousarray(img[..., i]) for i, n in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (attributes or {}).items():
        header[k] = str(v)

    def w(tmp):
        with OpenEXR.File(header, channels) as f:
            f.write(tmp)

    return atomic_write(path, w, suffix=".exr")


def read_exr(path: str) -> tuple[np.ndarray, dict]:
    """Read an EXR as ``([H, W, C] float32, header dict)``; channels ordered R, G, B, A / Y.

    Raises:
        OSError / RuntimeError: unreadable or truncated file.
    """
    import OpenEXR

    with OpenEXR.File(path, separate_channels=True) as f:
        ch = f.channels()
        header = dict(f.header())
        if any(c in ch for c in ("R", "G", "B")):
            order = [c for c in ("R", "G", "B", "A") if c in ch]
        else:  # luminance (+ alpha) images; anything else in name order
            order = [c for c in ("Y", "A") if c in ch] or sorted(ch)
        img = np.stack([np.array(ch[c].pixels, dtype=np.float32) for c in order], axis=-1)
    return img, header


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1)."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def tonemap(image: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """Linear radiance -> 8-bit sRGB with a fixed exposure (default: the 99th percentile of the
    non-zero pixels maps to 1)."""
    rgb = np.asarray(image, np.float32)[..., :3]
    if exposure is None:
        nz = rgb[rgb.max(-1) > 0]
        p = float(np.percentile(nz.max(-1), 99)) if nz.size else 1.0
        exposure = 1.0 / p if p > 0 else 1.0
    return (srgb_encode(rgb * exposure) * 255.0 + 0.5).astype(np.uint8)


def false_colour(values: np.ndarray, mask: np.ndarray | None = None, cmap: str = "viridis",
                 vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """A scalar [H, W] map -> [H, W, 3] uint8 with a matplotlib colour map (masked pixels black)."""
    import matplotlib

    v = np.asarray(values, float)
    m = np.isfinite(v) if mask is None else (np.asarray(mask, bool) & np.isfinite(v))
    lo = vmin if vmin is not None else (float(v[m].min()) if m.any() else 0.0)
    hi = vmax if vmax is not None else (float(v[m].max()) if m.any() else 1.0)
    t = np.clip((v - lo) / (hi - lo if hi > lo else 1.0), 0, 1)
    rgb = matplotlib.colormaps[cmap](np.where(m, t, 0.0))[..., :3]
    rgb[~m] = 0
    return (rgb * 255 + 0.5).astype(np.uint8)


def write_png(path: str, image: np.ndarray) -> str:
    """Write uint8 ``[H, W, 3|4]`` (or float in [0, 1]) as PNG, atomically. 16-bit if uint16."""
    from PIL import Image

    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        img = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)

    def w(tmp):
        if img.dtype == np.uint16:
            _write_png16(tmp, img)
        else:
            Image.fromarray(img).save(tmp, format="PNG")

    return atomic_write(path, w, suffix=".png")


def _write_png16(path: str, img: np.ndarray):
    """16-bit RGB(A) PNG (Pillow cannot write 16-bit colour)."""
    import struct
    import zlib

    h, w = img.shape[:2]
    c = 1 if img.ndim == 2 else img.shape[2]
    ctype = {1: 0, 3: 2, 4: 6}[c]
    data = np.asarray(img, ">u2").reshape(h, w * c)
    raw = b"".join(b"\x00" + row.tobytes() for row in data)

    def chunk(tag, payload):
        return (struct.pack(">I", len(payload)) + tag + payload
                + struct.pack(">I", zlib.crc32(tag + payload) & 0xFFFFFFFF))

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, ctype, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw, 6)))
        f.write(chunk(b"IEND", b""))


# ---- output folders ------------------------------------------------------------------------------

#: the record of what difftrans wrote into an output folder
OUTPUTS_MANIFEST = "difftrans-outputs.json"
OUTPUTS_FORMAT = "difftrans-outputs"
OUTPUTS_VERSION = 1
#: a plain file name: ASCII letters, digits, ``_``, ``-``, ``.``; not starting with ``.`` or ``-``
_SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,254}")
#: temporary entries (``atomic_write``, probes, staging folders): never the user's files
_TMP_PREFIX = ".tmp-"
_OVERWRITE = "pass --overwrite (overwrite=True in Python)"


def check_output_name(name, field: str = "name") -> str:
    """``name`` if it is a plain file name that stays in its folder, else ValueError naming ``field``.

    Allowed: 1–255 ASCII letters, digits, ``_``, ``-`` and ``.``, not starting with ``.`` or
    ``-``, without ``..``: no path separator, no parent folder, no hidden file, no option look-alike.
    """
    if not isinstance(name, str) or not _SAFE_NAME.fullmatch(name) or ".." in name:
        raise FieldError(field, f"{name!r} cannot be used as a file name; use 1-255 ASCII letters, "
                         "digits, '_', '-' or '.', not starting with '.' or '-' and without '..' "
                         "(no path separators).")
    return name


def output_path(out: str, name: str, field: str = "name") -> str:
    """The path of file ``name`` directly inside folder ``out``, after :func:`check_output_name`.

    Raises:
        ValueError: ``name`` is not a plain file name, or a folder of that name is in the way.
    """
    path = os.path.join(out, check_output_name(name, field))
    if os.path.isdir(path) and not os.path.islink(path):
        raise FieldError(field, f"{path!r} is a folder, so the file {name!r} cannot be written; "
                         "move the folder away or choose another output folder.")
    return path


def _probe(folder: str) -> None:
    """Create and remove a temporary folder in ``folder`` (raises OSError when it cannot)."""
    os.rmdir(tempfile.mkdtemp(prefix=_TMP_PREFIX + "probe-", dir=folder))


def _nearest_existing(path: str) -> str:
    while not os.path.lexists(path):
        parent = os.path.dirname(path)
        if parent == path:
            break
        path = parent
    return path


def check_output_folder(out, field: str = "--out") -> str:
    """Check, without creating anything, that ``out`` is (or can be made) a folder this process
    can write; returns its absolute path.

    Raises:
        ValueError: naming ``field``: empty, an existing file, below a file, a broken link, or not
            writable (read-only, no permission, a virtual file system such as ``/proc``).
    """
    if not isinstance(out, str | os.PathLike) or not os.fspath(out).strip():
        raise FieldError(field, "empty; give an output folder (it is created when missing).")
    out = os.fspath(out)
    path = os.path.abspath(out)
    if os.path.lexists(path) and not os.path.exists(path):
        raise FieldError(field, f"{out!r} is a broken symbolic link; remove it or choose another folder.")
    if os.path.exists(path) and not os.path.isdir(path):
        raise FieldError(field, f"{out!r} is a file, not a folder; give a folder (it is created "
                         "when missing) or move the file away.")
    base = _nearest_existing(path)
    if not os.path.isdir(base):
        raise FieldError(field, f"{out!r} cannot be created: {base!r} is a file, not a folder; "
                         "choose another output folder.")
    try:
        _probe(base)
    except OSError as exc:
        what = f"write in {out!r}" if base == path else f"create {out!r} in {base!r}"
        raise FieldError(field, f"cannot {what} ({exc.strerror or exc}); choose a folder you "
                         "can write.") from None
    return path


def check_output_file(path, field: str = "--out") -> str:
    """Check, without creating anything, that file ``path`` can be written (its folder exists or
    can be made and is writable; ``path`` itself is not a folder); returns its absolute path."""
    if not isinstance(path, str | os.PathLike) or not os.fspath(path).strip():
        raise FieldError(field, "empty; give a file path.")
    path = os.fspath(path)
    full = os.path.abspath(path)
    if os.path.isdir(full):
        raise FieldError(field, f"{path!r} is a folder; give the path of a file (e.g. "
                         f"{os.path.join(path, 'out.json')!r}).")
    check_output_folder(os.path.dirname(full), field)
    return full


def check_output_relpath(name, field: str = "name") -> str:
    """``name`` if it is a relative path of plain file names (:func:`check_output_name` for each
    ``/``-separated part, e.g. ``charts/claim.png``), else ValueError naming ``field``."""
    if not isinstance(name, str) or not name:
        return check_output_name(name, field)
    for part in name.split("/"):
        check_output_name(part, field)
    return name


def _sha256(path: str) -> str | None:
    import hashlib

    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return None
    return h.hexdigest()


def _stat(path: str, digest: bool = False) -> dict | None:
    """Size and modification time of ``path`` (and, with ``digest``, its SHA-256), or None."""
    try:
        st = os.lstat(path)
    except OSError:
        return None
    rec = {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
    if digest and os.path.isfile(path) and not os.path.islink(path):
        rec["sha256"] = _sha256(path)
    return rec


def _relpath_ok(name) -> bool:
    try:
        check_output_relpath(name)
    except ValueError:
        return False
    return True


class OutputFolder:
    """The files one command writes into one output folder, and the record of them.

    Use: construct before any work (checks the folder and who made it), :meth:`check_names`
    with the names a run will write as soon as they are known, :meth:`begin` just before writing
    (records them as pending, so an interrupted run's files are still known as difftrans's),
    :meth:`path` for each file, :meth:`commit` with the names written (removes files the previous
    run of the same command recorded and this one did not rewrite, then records the new set).

    A file is difftrans's own when ``difftrans-outputs.json`` records it (for any command) and it
    is unchanged since (same size and modification time, or same size and SHA-256: a copied or
    cloned folder whose record came along), or is pending from an interrupted run. Anything else
    in the folder is the user's: never removed; replaced only with ``overwrite``. A file named
    like the record that is not one is the user's too.

    Names are plain file names or relative paths of them (``charts/claim.png``): nothing is ever
    written outside the folder. A ``shared`` folder is one the user keeps other files in (the
    study's ``experiments/`` beside notebooks, the repository root for ``BENCHMARKS.md``): its
    other files never stop a run; only a file of a name the run writes does.
    """

    def __init__(self, out: str, command: str, *, overwrite: bool = False, field: str = "--out",
                 shared: bool = False):
        self.out = os.fspath(out)
        self.command = command
        self.overwrite = bool(overwrite)
        self.field = field
        self.shared = bool(shared)
        check_output_folder(self.out, field)
        self._runs = self._read()
        #: the record as this run found it: what a commit may remove is judged against it alone
        self._found = self._runs
        if (self._runs is None and os.path.lexists(self.manifest) and not self.overwrite):
            raise FieldError(field, f"{self.manifest!r} is not a record difftrans wrote (it is "
                             "the name of the record of a folder's outputs); move it away, choose "
                             f"another folder, or {_OVERWRITE} to replace it.")
        if os.path.isdir(self.out) and self._runs is None and not self.overwrite and not self.shared:
            foreign = self._foreign()
            if foreign:
                shown = ", ".join(repr(n) for n in foreign[:3]) + (", ..." if len(foreign) > 3 else "")
                raise FieldError(
                    field, f"{self.out!r} already holds files that difftrans did not write "
                    f"({shown}); choose a new or empty folder, or {_OVERWRITE} to write there anyway "
                    "(only files of the names difftrans writes are replaced; nothing is deleted).")

    # ---- the record ---------------------------------------------------------------------------
    @property
    def manifest(self) -> str:
        return os.path.join(self.out, OUTPUTS_MANIFEST)

    def _read(self) -> dict | None:
        """{command: {name: stat dict | None (pending)}}, or None when there is no usable record."""
        try:
            with open(self.manifest, encoding="utf-8") as f:
                doc = json.load(f)
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("format") != OUTPUTS_FORMAT or not isinstance(doc.get("runs"), dict):
            return None
        runs = {}
        for cmd, run in doc["runs"].items():
            files = run.get("files") if isinstance(run, dict) else None
            if not isinstance(files, dict):
                continue
            # a name that is not a plain file name is never trusted (nothing outside is touched)
            runs[str(cmd)] = {n: (s if isinstance(s, dict) else None) for n, s in files.items()
                              if _relpath_ok(n)}
        return runs

    def _write(self, runs: dict, complete: dict) -> None:
        doc = {"format": OUTPUTS_FORMAT, "version": OUTPUTS_VERSION,
               "note": "the files difftrans wrote into this folder; later runs replace or remove "
                       "only these (and only while unchanged)",
               "runs": {cmd: {"complete": complete.get(cmd, True), "files": files}
                        for cmd, files in sorted(runs.items()) if files}}
        write_json(self.manifest, doc)

    def owned(self, name: str, runs: dict | None = None) -> bool:
        """Whether the file ``name`` in the folder is difftrans's own (see the class docstring),
        by the record ``runs`` (default: the current one)."""
        path = os.path.join(self.out, name)
        now = _stat(path)
        for files in ((self._runs if runs is None else runs) or {}).values():
            if name in files:
                rec = files[name]
                if rec is None or now is None or (rec.get("size"), rec.get("mtime_ns")) == (
                        now["size"], now["mtime_ns"]):
                    return True
                if (rec.get("size") == now["size"] and isinstance(rec.get("sha256"), str)
                        and rec["sha256"] == _sha256(path)):
                    return True
        return False

    def _foreign(self) -> list[str]:
        return sorted(n for n in os.listdir(self.out)
                      if not n.startswith(_TMP_PREFIX) and n != OUTPUTS_MANIFEST and not self.owned(n))

    # ---- a run --------------------------------------------------------------------------------
    def check_names(self, names: Iterable[str]) -> list[str]:
        """Refuse (ValueError) names that are not plain file names, or that would replace a file
        that is not difftrans's own (unless ``overwrite``); nothing is written."""
        names = [check_output_relpath(n, f"{self.field} file") for n in names]
        clash = []
        for n in names:
            self.path(n)
            if os.path.lexists(os.path.join(self.out, n)) and not self.owned(n):
                clash.append(n)
        if clash and not self.overwrite:
            shown = ", ".join(repr(n) for n in clash[:3]) + (", ..." if len(clash) > 3 else "")
            raise FieldError(
                self.field, f"{self.out!r} holds {shown}, which difftrans did not write (or which "
                f"changed since it did); move {'it' if len(clash) == 1 else 'them'} away, choose "
                f"another folder, or {_OVERWRITE} to replace {'it' if len(clash) == 1 else 'them'}.")
        return names

    def begin(self, names: Iterable[str]) -> list[str]:
        """:meth:`check_names`, create the folder and record ``names`` as pending."""
        names = self.check_names(names)
        os.makedirs(self.out, exist_ok=True)
        self.makedirs(names)
        # the record as it is now: another command may have written into the folder since
        runs = {k: dict(v) for k, v in (self._read() or {}).items()}
        runs[self.command] = dict((self._runs or {}).get(self.command, {}))
        mine = runs.setdefault(self.command, {})
        for n in names:
            mine[n] = None
        self._write(runs, {self.command: False})
        self._runs = runs
        return names

    def path(self, name: str) -> str:
        """The path of ``name`` in the folder (a plain file name or a relative path of them, see
        :func:`output_path`); refused when a part of it is a file or a link, or it is a folder."""
        name = check_output_relpath(name, f"{self.field} file")
        *dirs, base = name.split("/")
        folder = self.out
        for d in dirs:
            folder = os.path.join(folder, d)
            if os.path.islink(folder) or (os.path.lexists(folder) and not os.path.isdir(folder)):
                raise FieldError(f"{self.field} file", f"{folder!r} is in the way of {name!r} (a "
                                 "file or a link where difftrans writes a folder); move it away or "
                                 "choose another output folder.")
        return output_path(folder, base, f"{self.field} file")

    def makedirs(self, names: Iterable[str]) -> None:
        """Create the folders the relative paths ``names`` need (inside the output folder)."""
        for n in names:
            os.makedirs(os.path.dirname(self.path(n)) or self.out, exist_ok=True)

    def commit(self, written: Iterable[str]) -> list[str]:
        """Record ``written`` as this command's files; remove the files this command's previous
        run recorded (as the record was found, before :meth:`begin`) that were not rewritten,
        only while unchanged. A recorded file the user changed is the user's from then on.
        Returns the names removed."""
        written = [check_output_relpath(n, f"{self.field} file") for n in written]
        found = self._found or {}
        removed = []
        for n in sorted(set(found.get(self.command, {})) - set(written)):
            p = os.path.join(self.out, n)
            if self.owned(n, found) and (os.path.islink(p) or os.path.isfile(p)):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(p)
                removed.append(n)
        runs = {cmd: {n: st for n, st in files.items() if n not in written}
                for cmd, files in (self._read() or {}).items() if cmd != self.command}
        runs[self.command] = {n: _stat(os.path.join(self.out, n), digest=True) for n in written
                              if os.path.lexists(os.path.join(self.out, n))}
        self._write(runs, {})
        self._runs = self._found = runs
        return removed

    @contextlib.contextmanager
    def staging(self) -> Iterator[str]:
        """A temporary folder inside the output folder (a hidden ``.tmp-`` entry: never the
        user's, never outside ``out``) for a writer that names its own files; removed on exit.
        Move its files in with :meth:`install`."""
        os.makedirs(self.out, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=f"{_TMP_PREFIX}{self.command}-", dir=self.out)
        try:
            yield tmp
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def install(self, staged: str) -> list[str]:
        """Move every file of the staging folder ``staged`` into the output folder, recorded as
        this command's run (:meth:`begin`, the moves, :meth:`commit`). Returns the names."""
        names = self.begin(sorted(os.listdir(staged)))
        umask = os.umask(0)
        os.umask(umask)
        for n in names:
            src = os.path.join(staged, n)
            os.chmod(src, 0o666 & ~umask)
            try:
                os.replace(src, self.path(n))
            except OSError as exc:  # another file system (a mount point): copy then rename
                if exc.errno != errno.EXDEV:
                    raise
                atomic_write(self.path(n), lambda tmp, src=src: shutil.copyfile(src, tmp))
        self.commit(names)
        return names
