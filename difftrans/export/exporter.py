"""``export(params.json, fmt, out_dir)``: validate everything, generate everything in memory, then
write the files into a temporary folder and move them into ``out_dir``.

Formats and the files they write (``MODEL`` = the params' model name):

=========== ==============================================================================
``glsl``    ``difftrans_MODEL.glsl`` (GLSL 330 core, no ``#version``) and ``glsl.json``
            (its entry points, uniforms, textures and notes)
``hlsl``    ``difftrans_MODEL.hlsl`` and ``hlsl.json``
``textures`` every lookup table as ``NAME.linear16.png`` + ``NAME.linear.exr`` and
            ``textures.json`` (sizes, axes, scales, and the non-table constants)
``json``    ``engine.json``: constants with units, the blur kernel, engine profile settings,
            and what does not map
``gltf``    ``difftrans_MODEL.gltf`` + ``difftrans_MODEL.bin``: the scene's mesh (metres) with a
            PBR material carrying KHR_materials_volume, KHR_materials_diffuse_transmission and
            KHR_materials_ior (needs ``scene``: checked against the params' ``scene_hash``)
=========== ==============================================================================

Nothing is half-written on error: the params file is validated and every file's content computed
before the first byte is written; files go to a hidden temporary folder inside ``out_dir``
(through :func:`difftrans.imageio.atomic_write`) and are then moved in with ``os.replace``.
:func:`export` guards the folder as every command does (``difftrans-outputs.json``, one record per
format): a user's files are never replaced without ``overwrite``, a rerun of a format removes
only the files its previous run wrote, and the files of other formats stay.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable

from .. import imageio
from ..errors import FieldError
from ..paramsfile import LoadedParams, load_params
from .codegen import DIALECTS
from .engine import engine_mapping
from .gltf import check_scene, gltf_files
from .luts import model_luts
from .shaders import shader_interface, shader_source
from .textures import write_textures

FORMATS = ("glsl", "hlsl", "textures", "json", "gltf")

__all__ = ["FORMATS", "export", "export_loaded", "export_command", "shader_filename"]


def shader_filename(model_name: str, dialect: str) -> str:
    return f"difftrans_{model_name}.{dialect}"


def _plan(lp: LoadedParams, fmt: str, scene=None) -> dict[str, Callable[[str], None]]:
    """file name -> writer(folder); every content computed here, before anything is written."""
    if scene is not None and fmt != "gltf":
        raise FieldError("--scene", f"only the gltf format reads a scene, not {fmt!r}.")
    if fmt == "gltf":
        files = gltf_files(lp, check_scene(lp, scene))

        def write_bytes(folder, name, data):
            imageio.atomic_write(os.path.join(folder, name), lambda tmp: _write_bytes(tmp, data))

        return {name: (lambda folder, name=name, data=data: write_bytes(folder, name, data))
                for name, data in files.items()}
    if fmt in DIALECTS:
        d = DIALECTS[fmt]
        src = shader_source(lp, d)
        try:
            src.code.encode("ascii")
        except UnicodeEncodeError as exc:  # drivers differ on non-ASCII source text
            raise FieldError(fmt, f"generated code is not ASCII ({exc}).") from None
        name = shader_filename(lp.name, d.ext)
        iface = shader_interface(src, lp, name)

        def write_code(folder, code=src.code, name=name):
            imageio.atomic_write(os.path.join(folder, name), lambda tmp: _write_text(tmp, code))

        return {name: write_code,
                f"{fmt}.json": lambda folder: imageio.write_json(os.path.join(folder, f"{fmt}.json"), iface)}
    if fmt == "textures":
        luts = model_luts(lp)
        for lut in luts:
            if not lut.data.size or not (lut.data >= 0).all():
                raise FieldError(f"params[{lut.param!r}]", "a table must be non-negative to store as PNG16.")
        return {"textures": lambda folder: write_textures(lp, luts, folder)}
    if fmt == "json":
        doc = engine_mapping(lp)
        return {"engine.json": lambda folder: imageio.write_json(os.path.join(folder, "engine.json"), doc)}
    raise FieldError("format", f"use one of {', '.join(FORMATS)}, got {fmt!r}.")


def _write_bytes(path: str, data: bytes):
    with open(path, "wb") as f:
        f.write(data)


def _write_text(path: str, text: str):
    with open(path, "w", encoding="ascii") as f:
        f.write(text)


def export_loaded(lp: LoadedParams, fmt: str, out_dir: str, scene=None, *,
                  overwrite: bool | None = None) -> list[str]:
    """Export an already loaded model (see :func:`export`); returns the written paths.

    ``overwrite``: None writes without an output record (the caller owns ``out_dir``); a bool
    guards the folder as every command does (:class:`~difftrans.imageio.OutputFolder`, one record
    per format, ``export-<fmt>``): a non-empty folder or a file difftrans did not write is refused
    unless True, before anything is computed."""
    out_dir = os.path.abspath(out_dir)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise FieldError("--out", f"{out_dir!r} exists and is not a folder.")
    guard = None if overwrite is None else imageio.OutputFolder(out_dir, f"export-{fmt}", overwrite=overwrite)
    plan = _plan(lp, fmt, scene)
    created = not os.path.exists(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    # staged inside the folder (a hidden .tmp- entry, never a user's file): an interrupted
    # export leaves nothing beside --out
    tmp = tempfile.mkdtemp(prefix=".tmp-export-", dir=out_dir)
    try:
        for writer in plan.values():
            writer(tmp)
        names = sorted(os.listdir(tmp))
        if guard is not None:
            guard.begin(names)  # refuses a user's file of one of these names
        for n in names:  # atomic_write's temporary files are private (0600); these are for sharing
            os.chmod(os.path.join(tmp, n), 0o644)
            os.replace(os.path.join(tmp, n), os.path.join(out_dir, n))
        os.rmdir(tmp)
        if guard is not None:
            guard.commit(names)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)
        if created:
            with contextlib.suppress(OSError):
                os.rmdir(out_dir)  # only when empty: nothing was moved in
        raise
    return [os.path.join(out_dir, n) for n in names]


def export(params_path: str, fmt: str, out_dir: str, scene=None, overwrite: bool = False) -> list[str]:
    """Export a fitted ``params.json`` as ``fmt`` (glsl|hlsl|textures|json|gltf) into ``out_dir``.

    Args:
        scene: for ``gltf`` only: the scene the parameters were fitted on (a preset name, a
            ``.toml`` path or a :class:`~difftrans.scene.Scene`).
        overwrite: write into a folder holding files difftrans did not write, and replace a
            file of a name the format writes (as ``--overwrite``); without it, refused.

    Returns:
        the paths written.

    Raises:
        ValueError: unknown format, an invalid params file, or (``--scene``) a missing or wrong
            scene (nothing is written).
    """
    if fmt not in FORMATS:
        raise FieldError("format", f"use one of {', '.join(FORMATS)}, got {fmt!r}.")
    return export_loaded(load_params(params_path), fmt, out_dir, scene, overwrite=bool(overwrite))


def export_command(params: str, fmt: str, out: str, scene: str | None = None, overwrite: bool = False) -> str:
    """What ``difftrans export PARAMS --format FMT --out DIR [--scene S] [--overwrite]`` runs: the
    one-line summary to print."""
    paths = export(params, fmt, out, scene, overwrite)
    return f"wrote {len(paths)} file(s) to {os.path.abspath(out)}: " + ", ".join(os.path.basename(p) for p in paths)
