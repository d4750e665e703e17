"""The scene description: a declarative TOML file loaded into typed, validated objects.

Conventions: the world is measured in millimetres (mesh vertices after ``mesh.scale``, camera and
light positions); directions are unit 3-vectors in world space; angles in degrees in the file;
colours are linear RGB. Point and spot intensities are radiant intensity (W·sr⁻¹), directional
lights give irradiance (W·mm⁻²) on a plane facing them, environment radiance W·mm⁻²·sr⁻¹.

A scene is loaded once (:func:`load_scene`) into a frozen :class:`Scene`; every later stage keys its
cache on :meth:`Scene.hash` (without lights) plus :meth:`Light.hash`, so adding a light to a set
re-renders only that light. Validation errors are :class:`SceneError` and name the offending field.

Validation is strict and early: whole numbers are never rounded (``subdivisions = 2.5`` or even
``3.0`` is refused, as are booleans and strings where numbers go), every size has an upper bound
(mesh faces, atlas resolution, image size, light count; see :mod:`.meshes` and the constants
below) checked with its estimate *before* the mesh and its atlas are built, light names are safe
file names, and an object scene's camera must be outside the object (a fog scene's may be in the
volume). The README's "Limits" section lists every bound with its reason.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import numbers
import os
import re
import tomllib
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources

import numpy as np

from . import materials as _materials
from . import meshes as _meshes
from .errors import InputError

__all__ = [
    "SceneError", "Light", "Camera", "Boundary", "Solid", "Backdrop", "Scene",
    "load_scene", "scene_from_dict", "preset_scenes", "describe_presets", "check_light_name",
    "LIGHT_NAME_MAX", "MAX_LIGHTS", "MAX_RESOLUTION_SIDE", "MAX_PIXELS",
]

SCENE_FORMAT = 1


class SceneError(InputError):
    """A scene file is invalid; the message names the field and the fix."""


# ---- limits (the README's "Limits" section lists them with these reasons) -------------------
#: light names become file names (``<name>.exr``, ``heldout_<name>.png``): ASCII letters, digits,
#: ``_``, ``-`` and ``.``, starting with a letter, digit or ``_`` (so no ``/`` or ``\``, no ``..``
#: or hidden name, no option-like ``-x``), at most 64 characters, unique ignoring case (the
#: default macOS and Windows file systems are case-insensitive).
LIGHT_NAME_MAX = 64
LIGHT_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
#: lights in a scene: each is a separate ground-truth render.
MAX_LIGHTS = 1024
#: a light's intensity at most (W/sr, or W/mm² for a directional light): renders are float32
#: (≤ 3.4e38) and a point light 1 µm from the surface multiplies its intensity by 1e6
MAX_INTENSITY = 1e20
#: image size: pixels per side and in all (a float32 RGBA image per light at the maximum is 256 MiB).
MAX_RESOLUTION_SIDE = 8192
MAX_PIXELS = 4096 * 4096
#: labels (scene, material, solid names; the description) are text of bounded length.
MAX_LABEL = 200


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_)


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)


def _numbers(path: str, value, n: int):
    """The numbers of ``value`` (one number or a list), refusing strings and booleans."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise SceneError(f"{path}: expected {n} numbers, got {value.tolist()!r}.")
        return value.astype(float).reshape(-1)
    items = list(value) if isinstance(value, list | tuple) else [value]
    for x in items:
        if not _is_real(x):
            what = str(bool(x)).lower() if isinstance(x, bool | np.bool_) else repr(x)
            raise SceneError(f"{path}: expected {n} numbers, got {what}"
                             + (f" in {value!r}" if isinstance(value, list | tuple) else "") + ".")
    return np.asarray([float(x) for x in items], float)


def _vec(path: str, value, n: int = 3, *, positive: bool = False, nonneg: bool = False,
         hi: float | None = None) -> tuple:
    arr = _numbers(path, value, n)
    if arr.size == 1 and n > 1:
        arr = np.repeat(arr, n)
    if arr.size != n:
        raise SceneError(f"{path}: expected {n} numbers, got {arr.size}.")
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"{path}: values must be finite, got {arr.tolist()}.")
    if positive and np.any(arr <= 0):
        raise SceneError(f"{path}: values must be > 0, got {arr.tolist()}.")
    if nonneg and np.any(arr < 0):
        raise SceneError(f"{path}: values must be >= 0, got {arr.tolist()}.")
    if hi is not None and np.any(arr > hi):
        raise SceneError(f"{path}: values must be <= {hi:g}, got {arr.tolist()}.")
    return tuple(float(x) for x in arr)


def _num(path: str, value, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, hi_open: bool = False) -> float:
    if not _is_real(value) or not math.isfinite(value):
        what = str(bool(value)).lower() if isinstance(value, bool | np.bool_) else repr(value)
        raise SceneError(f"{path}: expected a finite number, got {what}.")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise SceneError(f"{path}: must be {'>' if lo_open else '>='} {lo}, got {value}.")
    if hi is not None and (value > hi or (hi_open and value == hi)):
        raise SceneError(f"{path}: must be {'<' if hi_open else '<='} {hi}, got {value}.")
    return float(value)


def _int(path: str, value, lo: int, hi: int, what: str = "a whole number") -> int:
    """A whole number in [lo, hi]: floats (even 3.0) and booleans are refused, never rounded."""
    if _is_real(value) and not _is_int(value):
        fix = (f"write {int(value)}" if math.isfinite(value) and value == int(value)
               else f"write {math.floor(value)} or {math.ceil(value)}" if math.isfinite(value) else "")
        raise SceneError(f"{path}: expected {what} from {lo} to {hi}, got {value!r}; it is not "
                         f"rounded{': ' + fix if fix else ''}.")
    if not _is_int(value):
        got = str(bool(value)).lower() if isinstance(value, bool | np.bool_) else repr(value)
        raise SceneError(f"{path}: expected {what} from {lo} to {hi}, got {got}.")
    if not lo <= value <= hi:
        raise SceneError(f"{path}: expected {what} from {lo} to {hi}, got {value}.")
    return int(value)


def _bool(path: str, value) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise SceneError(f"{path}: expected true or false, got {value!r}.")
    return bool(value)


def _str(path: str, value, max_len: int = MAX_LABEL) -> str:
    if not isinstance(value, str):
        raise SceneError(f"{path}: expected a string, got {value!r}; quote it: \"{value}\".")
    if len(value) > max_len or any(ord(c) < 32 and c not in "\t" for c in value):
        raise SceneError(f"{path}: expected one line of at most {max_len} characters, got "
                         f"{len(value)} characters.")
    return value


def _table(path: str, value) -> dict:
    if not isinstance(value, dict):
        raise SceneError(f"{path}: expected a table ([{path}] or {{ key = value }}), got {value!r}.")
    return value


def _tables(path: str, value) -> list:
    if not isinstance(value, list):
        raise SceneError(f"{path}: expected an array of tables ([[{path}]] sections), got "
                         f"{type(value).__name__} {value!r}.")
    for i, t in enumerate(value):
        _table(f"{path}[{i}]", t)
    return value


def check_light_name(path: str, name) -> str:
    """Validate one light name (it becomes a file name); returns it.

    Rules: a string of 1 to :data:`LIGHT_NAME_MAX` characters from ASCII letters, digits, ``_``,
    ``-`` and ``.``, not starting with ``.`` or ``-``. (Uniqueness, ignoring case, is checked
    across the scene.)

    Raises:
        SceneError: naming ``path`` and the rule.
    """
    rule = (f"use 1 to {LIGHT_NAME_MAX} ASCII letters, digits, '_', '-' or '.', not starting with '.' "
            "or '-' (the name becomes a file name)")
    if not isinstance(name, str):
        raise SceneError(f"{path}: expected a string, got {name!r}; {rule}.")
    if not name:
        raise SceneError(f"{path}: empty; {rule}, or leave the field out for a default name.")
    if len(name) > LIGHT_NAME_MAX:
        raise SceneError(f"{path}: {len(name)} characters ({name[:20]!r}...); {rule}.")
    if not LIGHT_NAME_RE.fullmatch(name):
        bad = sorted({c for c in name if not re.fullmatch(r"[A-Za-z0-9_.-]", c)})
        why = (f"has {', '.join(repr(c) for c in bad)}" if bad else f"starts with {name[0]!r}")
        raise SceneError(f"{path}: {name!r} {why}; {rule}.")
    return name


def _check_unique_names(entries: list[tuple[str, str, str | None]]):
    """``entries``: (path of the name field, name, the set that generated it or None). Refuses
    a repeated name, ignoring case."""
    seen: dict[str, tuple[str, str, str | None]] = {}
    for path, name, gen in entries:
        key = name.casefold()
        if key in seen:
            opath, other, ogen = seen[key]
            who = f"a light of {ogen}" if ogen else opath.removesuffix(".name")
            same = "" if other == name else f" ({other!r}: the same file ignoring case, as on macOS and Windows)"
            what = f"this set generates {name!r}, already" if gen else f"{name!r} is already"
            raise SceneError(f"{path}: {what} the name of {who}{same}; light names must be unique "
                             "(they name output files): rename one.")
        seen[key] = (path, name, gen)


def _normalize(path: str, v) -> tuple:
    a = np.asarray(v, float)
    n = np.linalg.norm(a)
    if n < 1e-12:
        raise SceneError(f"{path}: direction must be non-zero.")
    return tuple(float(x) for x in a / n)


def _check_keys(path: str, table: dict, allowed: set[str]):
    _table(path, table)
    unknown = set(table) - allowed
    if unknown:
        raise SceneError(f"{path}: unknown field(s) {', '.join(sorted(unknown))}; "
                         f"allowed: {', '.join(sorted(allowed))}.")


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Light:
    """One light. ``type`` is ``point``, ``spot`` or ``directional``.

    Attributes:
        name: unique within the scene ignoring case, and a safe file name (see
            :func:`check_light_name`): outputs are named after it.
        intensity: RGB; W/sr for point/spot, W/mm² irradiance for directional.
        position: [3] mm (point, spot).
        direction: [3] unit vector the light travels along (directional, spot axis).
        cutoff_angle / beam_width: spot cone half-angles in degrees (Mitsuba's meaning: full
            intensity inside beam_width, linear fall-off in angle to zero at cutoff_angle).
    """

    name: str
    type: str
    intensity: tuple
    position: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, -1.0)
    cutoff_angle: float = 20.0
    beam_width: float = 15.0

    def to_dict(self) -> dict:
        d = {"name": self.name, "type": self.type, "intensity": list(self.intensity)}
        if self.type in ("point", "spot"):
            d["position"] = list(self.position)
        if self.type in ("spot", "directional"):
            d["direction"] = list(self.direction)
        if self.type == "spot":
            d["cutoff_angle"], d["beam_width"] = self.cutoff_angle, self.beam_width
        return d

    def hash(self) -> str:
        """Hash of what changes the image (the name does not)."""
        d = self.to_dict()
        d.pop("name")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def scaled(self, factor: float, name: str | None = None) -> Light:
        return replace(self, intensity=tuple(float(x) * factor for x in self.intensity),
                       name=name or self.name)


@dataclass(frozen=True)
class Camera:
    """Perspective pinhole camera. ``fov`` is the horizontal field of view in degrees."""

    origin: tuple = (0.0, 0.0, 60.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov: float = 30.0
    resolution: tuple = (64, 64)  # (width, height) pixels

    def to_dict(self) -> dict:
        return {"origin": list(self.origin), "target": list(self.target), "up": list(self.up),
                "fov": self.fov, "resolution": list(self.resolution)}


@dataclass(frozen=True)
class Boundary:
    """The object's surface. ``index_matched`` (a ``null`` BSDF: light enters unrefracted, so point
    lights are reachable by next-event estimation) or ``rough_dielectric`` (GGX, η, roughness α)."""

    type: str = "index_matched"
    eta: float | None = None  # None: the material's η
    roughness: float = 0.3

    def to_dict(self) -> dict:
        return {"type": self.type, "eta": self.eta, "roughness": self.roughness}


@dataclass(frozen=True)
class Solid:
    """An opaque diffuse object (intersects fog volumes, casts shadows)."""

    name: str
    mesh: _meshes.MeshData = field(compare=False, repr=False)
    reflectance: tuple = (0.8, 0.8, 0.8)
    spec: dict = field(default_factory=dict, compare=False, repr=False)


@dataclass(frozen=True)
class Backdrop:
    """A textured diffuse quad behind a fog volume (facing the camera).

    Attributes:
        center: [3] mm; size: (width, height) mm; normal: facing direction;
        color0/color1: checkerboard reflectances; checks: squares across the width.
    """

    center: tuple
    size: tuple
    normal: tuple
    color0: tuple = (0.1, 0.1, 0.1)
    color1: tuple = (0.8, 0.8, 0.8)
    checks: int = 8

    def to_dict(self) -> dict:
        return {"center": list(self.center), "size": list(self.size), "normal": list(self.normal),
                "color0": list(self.color0), "color1": list(self.color1), "checks": self.checks}


@dataclass(frozen=True, eq=False)
class Scene:
    """A validated scene. Build with :func:`load_scene` / :func:`scene_from_dict`."""

    name: str
    description: str
    kind: str  # "object" (translucent object) or "fog" (thin medium in front of a backdrop)
    mesh: _meshes.MeshData
    mesh_spec: dict
    material: _materials.Material
    boundary: Boundary
    camera: Camera
    lights: tuple[Light, ...]
    heldout: tuple[str, ...]
    background: tuple  # constant environment radiance RGB (0 = black)
    solids: tuple[Solid, ...] = ()
    backdrop: Backdrop | None = None
    allow_open: bool = False
    spec: dict = field(default_factory=dict, repr=False)

    # ---- derived -------------------------------------------------------------------------
    @property
    def resolution(self) -> tuple[int, int]:
        return self.camera.resolution

    @property
    def eta(self) -> float:
        return self.boundary.eta if self.boundary.eta is not None else self.material.eta

    @property
    def train_lights(self) -> tuple[Light, ...]:
        return tuple(lt for lt in self.lights if lt.name not in self.heldout)

    @property
    def heldout_lights(self) -> tuple[Light, ...]:
        return tuple(lt for lt in self.lights if lt.name in self.heldout)

    def light(self, name: str) -> Light:
        for lt in self.lights:
            if lt.name == name:
                return lt
        raise InputError(f"no light named {name!r}; lights: {[lt.name for lt in self.lights]}")

    def geometry_dict(self) -> dict:
        """Everything except the lights and split that changes an image or a pass."""
        return {
            "format": SCENE_FORMAT,
            "kind": self.kind,
            "mesh": self.mesh.hash(),
            "material": self.material.to_dict() | {"name": ""},
            "boundary": self.boundary.to_dict() | {"eta": self.eta},
            "camera": self.camera.to_dict(),
            "background": list(self.background),
            "solids": [{"mesh": s.mesh.hash(), "reflectance": list(s.reflectance)} for s in self.solids],
            "backdrop": self.backdrop.to_dict() if self.backdrop else None,
        }

    @cached_property
    def _hash(self) -> str:
        return hashlib.sha256(json.dumps(self.geometry_dict(), sort_keys=True).encode()).hexdigest()[:20]

    def hash(self) -> str:
        """Content hash of the scene without its lights (mesh bytes included)."""
        return self._hash

    def full_hash(self) -> str:
        """Hash including every light and the held-out split."""
        d = {"scene": self.hash(), "lights": [lt.to_dict() for lt in self.lights],
             "heldout": list(self.heldout)}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:20]

    def with_resolution(self, width: int, height: int) -> Scene:
        _check_resolution("camera.resolution", (width, height))
        return replace(self, camera=replace(self.camera, resolution=(int(width), int(height))),
                       spec=self.spec)

    def with_material(self, material: _materials.Material) -> Scene:
        return replace(self, material=material, name=f"{self.name}", spec=self.spec)

    def with_lights(self, lights, heldout=None) -> Scene:
        """This scene with other lights (names checked as in a scene file) and split.

        Raises:
            SceneError: no light, an unsafe or repeated name, too many lights, an unknown
                held-out name.
        """
        lights = tuple(lights)
        if not lights:
            raise SceneError("lights: a scene needs at least one light (as a scene file's "
                             "[[lights]]); pass one or more Light values.")
        if len(lights) > MAX_LIGHTS:
            raise SceneError(f"lights: {len(lights)} lights, the limit is {MAX_LIGHTS} (each is a "
                             "ground-truth render).")
        entries = [(f"lights[{i}].name", check_light_name(f"lights[{i}].name", lt.name), None)
                   for i, lt in enumerate(lights)]
        _check_unique_names(entries)
        names = [lt.name for lt in lights]
        held = tuple(heldout) if heldout is not None else tuple(h for h in self.heldout if h in names)
        missing = [str(h) for h in held if h not in names]
        if missing:
            raise SceneError(f"split.heldout: no light named {', '.join(missing)}; lights: "
                             f"{', '.join(names)}.")
        return replace(self, lights=lights, heldout=held, spec=self.spec)

    def summary(self) -> str:
        w, h = self.resolution
        return (f"{self.name}: {self.kind} scene, mesh {self.mesh.source} "
                f"({len(self.mesh.faces)} faces, {'watertight' if self.mesh.watertight else 'OPEN'}), "
                f"material {self.material.name}, {self.boundary.type} boundary, {len(self.lights)} "
                f"lights ({len(self.heldout)} held out), {w}x{h} px")


# ---------------------------------------------------------------------------------------------
def _check_resolution(path, res) -> tuple[int, int]:
    """(width, height) in whole pixels, at most :data:`MAX_RESOLUTION_SIDE` per side and
    :data:`MAX_PIXELS` in all (checked before anything is allocated)."""
    if isinstance(res, str | bytes | dict) or not hasattr(res, "__len__") or len(res) != 2:
        raise SceneError(f"{path}: expected [width, height], got {res!r}.")
    w, h = res
    for v in (w, h):
        if _is_real(v) and not _is_int(v):
            raise SceneError(f"{path}: width and height must be positive whole numbers, got "
                             f"{list(res)}; they are not rounded.")
        if not _is_int(v) or v <= 0:
            raise SceneError(f"{path}: width and height must be positive whole numbers, got {list(res)}.")
    w, h = int(w), int(h)
    if w * h > MAX_PIXELS or max(w, h) > MAX_RESOLUTION_SIDE:
        raise SceneError(f"{path}: {w}x{h} is larger than 4096x4096 ({w * h:,} pixels, about "
                         f"{w * h * 16 / 2**30:,.1f} GiB per light as float32 RGBA); the limit is "
                         f"{MAX_PIXELS:,} pixels and {MAX_RESOLUTION_SIDE} per side.")
    return (w, h)


_MESH_KEYS = {"shape", "path", "scale", "translate", "uv", "atlas_resolution", "flat", "allow_open"}


def _mesh_error(path: str, exc: Exception) -> SceneError:
    """A meshes-module ValueError ("mesh.x: ..." / "mesh: ...") re-rooted at ``path``."""
    msg = str(exc)
    if msg.startswith("mesh.") or msg.startswith("mesh:"):
        head, sep, rest = msg.partition(": ")
        return SceneError(head.replace("mesh", path) + sep + rest)
    return SceneError(f"{path}: {msg}")


def _mesh_fields(path: str, t: dict) -> dict:
    """Every field of a mesh table checked, and a built-in's face count estimated, without
    building anything."""
    _table(path, t)
    if ("shape" in t) == ("path" in t):
        raise SceneError(f"{path}: give exactly one of 'shape' (built-in: "
                         f"{', '.join(_meshes.BUILTIN_SHAPES)}) or 'path' (OBJ/PLY/GLB/STL file).")
    out = {"scale": _num(f"{path}.scale", t.get("scale", 1.0), lo=0.0, lo_open=True),
           "translate": _vec(f"{path}.translate", t.get("translate", (0, 0, 0))),
           "uv": t.get("uv", "auto")}
    if out["uv"] not in ("auto", "xatlas", "spherical", "file"):
        raise SceneError(f"{path}.uv: unknown mode {out['uv']!r}; use auto, xatlas, spherical or file.")
    try:
        out["atlas_resolution"] = _meshes._check_atlas_resolution(t.get("atlas_resolution", 512))
    except ValueError as exc:
        raise _mesh_error(path, exc) from None
    if "allow_open" in t:
        _bool(f"{path}.allow_open", t["allow_open"])
    if "shape" in t:
        shape = t["shape"]
        if not isinstance(shape, str):
            raise SceneError(f"{path}.shape: expected a name ({', '.join(_meshes.BUILTIN_SHAPES)}), got {shape!r}.")
        params = {k: v for k, v in t.items() if k not in _MESH_KEYS}
        try:
            _meshes.check_shape_params(shape, params)
            n = _meshes.estimate_faces(shape, params)
        except ValueError as exc:
            raise _mesh_error(path, exc) from None
        if n > _meshes.MAX_FACES:  # builtin() says it with the fields and the estimate
            try:
                _meshes.builtin(shape, **params)
            except ValueError as exc:
                raise _mesh_error(path, exc) from None
        out["flat"] = _bool(f"{path}.flat", t.get("flat", shape == "box"))
        out["params"] = params
    else:
        extra = set(t) - _MESH_KEYS
        if extra:
            raise SceneError(f"{path}: unknown field(s) {', '.join(sorted(extra))} for a mesh file.")
        out["path"] = _str(f"{path}.path", t["path"], 4096)
        out["flat"] = _bool(f"{path}.flat", t.get("flat", False))
    return out


def _parse_mesh(path: str, t: dict, base_dir: str | None) -> tuple[_meshes.MeshData, dict]:
    """Validate every field, estimate the size, then build (the atlas is the heavy part)."""
    f = _mesh_fields(path, t)
    try:
        if "path" in f:
            p = f["path"]
            if base_dir and not os.path.isabs(p):
                p = os.path.join(base_dir, p)
            tm = _meshes.load_mesh_file(p)
            source = p
        else:
            tm = _meshes.builtin(t["shape"], **f["params"])
            source = f"builtin:{t['shape']}"
        mesh = _meshes.make_mesh(tm, source=source, scale=f["scale"], translate=f["translate"],
                                 uv_mode=f["uv"], atlas_resolution=f["atlas_resolution"],
                                 flat=f["flat"])
    except (FileNotFoundError, ValueError) as exc:
        raise _mesh_error(path, exc) from None
    return mesh, dict(t)


def _solid_fields(i: int, s: dict) -> tuple[str, tuple, dict]:
    """(name, reflectance, mesh table) of solids[i], checked without building the mesh."""
    s = dict(_table(f"solids[{i}]", s))
    refl = _vec(f"solids[{i}].reflectance", s.pop("reflectance", (0.8, 0.8, 0.8)), nonneg=True)
    if max(refl) > 1:
        raise SceneError(f"solids[{i}].reflectance: must be <= 1, got {list(refl)}.")
    sname = _str(f"solids[{i}].name", s.pop("name", f"solid{i}"), 64)
    _mesh_fields(f"solids[{i}]", s)
    return sname, refl, s


def _parse_material(t: dict) -> _materials.Material:
    _check_keys("material", t, {"preset", "sigma_a", "sigma_s_prime", "eta", "g", "name", "density"})
    density = _num("material.density", t.get("density", 1.0), lo=0.0, lo_open=True)
    eta_hi = _materials.ETA_MAX
    eta = _num("material.eta", t["eta"], lo=1.0, hi=eta_hi) if "eta" in t else None
    g = _num("material.g", t.get("g", 0.0), lo=-1.0, hi=1.0, lo_open=True, hi_open=True)
    name = _str("material.name", t["name"], 64) if "name" in t else None
    try:
        if "preset" in t:
            if "sigma_a" in t or "sigma_s_prime" in t:
                raise SceneError("material: give either 'preset' or 'sigma_a'+'sigma_s_prime', not both.")
            if not isinstance(t["preset"], str):
                raise SceneError(f"material.preset: expected a name, got {t['preset']!r}; choose "
                                 f"one of {', '.join(_materials.preset_names())}.")
            base = _materials.preset(t["preset"])
            m = _materials.Material(
                name or base.name,
                sigma_a=tuple(x * density for x in base.sigma_a),
                sigma_s_prime=tuple(x * density for x in base.sigma_s_prime),
                eta=base.eta if eta is None else eta, g=g)
        else:
            if "sigma_a" not in t or "sigma_s_prime" not in t:
                raise SceneError("material: give 'preset' (a Jensen et al. 2001 name) or both "
                                 "'sigma_a' and 'sigma_s_prime' (RGB, mm⁻¹).")
            sa = _vec("material.sigma_a", t["sigma_a"], nonneg=True)
            ss = _vec("material.sigma_s_prime", t["sigma_s_prime"], nonneg=True)
            m = _materials.Material(
                name or "custom",
                sigma_a=np.asarray(sa) * density, sigma_s_prime=np.asarray(ss) * density,
                eta=1.3 if eta is None else eta, g=g)
    except ValueError as exc:
        if isinstance(exc, SceneError):
            raise
        raise SceneError(str(exc)) from None
    st = float(np.max(m.sigma_t))
    if st > _materials.SIGMA_T_MAX:
        raise SceneError(
            f"material: extinction σt = {st:.3g} mm⁻¹ (σs′/(1 − g) + σa, times density "
            f"{density:g}) means a free path of {1e6 / st:.3g} nm, below the "
            f"{1e6 / _materials.SIGMA_T_MAX:g} nm limit (σt <= {_materials.SIGMA_T_MAX:g} mm⁻¹: "
            "radiative transfer needs free paths far above molecular size); lower "
            "material.density or the coefficients (they are per millimetre: divide values per "
            "metre by 1000).")
    return m


def _parse_light(path: str, t: dict, default_name: str) -> Light:
    allowed = {"type", "name", "intensity", "position", "direction", "target",
               "cutoff_angle", "beam_width"}
    _check_keys(path, t, allowed)
    typ = t.get("type", "point")
    if typ not in ("point", "spot", "directional"):
        raise SceneError(f"{path}.type: unknown light type {typ!r}; use point, spot or directional.")
    name = check_light_name(f"{path}.name", t["name"]) if "name" in t else default_name
    intensity = _vec(f"{path}.intensity", t.get("intensity", 1.0), nonneg=True, hi=MAX_INTENSITY)
    kw: dict = {"name": name, "type": typ, "intensity": intensity}
    if typ in ("point", "spot"):
        if "position" not in t:
            raise SceneError(f"{path}.position: a {typ} light needs a position (mm).")
        kw["position"] = _vec(f"{path}.position", t["position"])
    if typ in ("spot", "directional"):
        if "direction" in t:
            kw["direction"] = _normalize(f"{path}.direction", _vec(f"{path}.direction", t["direction"]))
        elif "target" in t:
            src = np.asarray(kw.get("position", (0, 0, 0)))
            if typ == "directional":
                raise SceneError(f"{path}: a directional light takes 'direction', not 'target'.")
            kw["direction"] = _normalize(f"{path}.target", np.asarray(_vec(f"{path}.target", t["target"])) - src)
        else:
            raise SceneError(f"{path}.direction: a {typ} light needs a direction"
                             + (" or a target." if typ == "spot" else "."))
    if typ == "spot":
        cut = _num(f"{path}.cutoff_angle", t.get("cutoff_angle", 20.0), lo=0.0, hi=90.0, lo_open=True)
        beam = _num(f"{path}.beam_width", t.get("beam_width", cut * 0.75), lo=0.0, hi=cut)
        kw["cutoff_angle"], kw["beam_width"] = cut, beam
    return Light(**kw)


def _ring_basis(axis):
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    helper = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 0, 1.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return a, e1, e2


def _check_set_prefix(path: str, t: dict, count: int) -> str:
    """The light-set name prefix: the prefix plus the largest index must be a valid light name."""
    digits = len(str(count - 1))
    prefix = t.get("name", "light")
    if not isinstance(prefix, str) or not prefix:
        raise SceneError(f"{path}.name: expected a non-empty prefix (lights are named <prefix>0, "
                         f"<prefix>1, ...), got {prefix!r}.")
    if len(prefix) + digits > LIGHT_NAME_MAX:
        raise SceneError(f"{path}.name: the prefix {prefix[:20]!r}... is {len(prefix)} characters; "
                         f"with {digits} digit(s) of index the light names must stay within "
                         f"{LIGHT_NAME_MAX}: use at most {LIGHT_NAME_MAX - digits}.")
    return check_light_name(f"{path}.name", prefix)


def _parse_light_set(path: str, t: dict, centre: np.ndarray, camera_dir: np.ndarray,
                     room: int = MAX_LIGHTS) -> list[Light]:
    allowed = {"type", "name", "pattern", "count", "radius", "axis", "elevation", "intensity",
               "phase", "cutoff_angle", "beam_width"}
    _check_keys(path, t, allowed)
    typ = t.get("type", "point")
    if typ not in ("point", "spot", "directional"):
        raise SceneError(f"{path}.type: unknown light type {typ!r}; use point, spot or directional.")
    pattern = t.get("pattern", "ring")
    if pattern not in ("ring", "sphere"):
        raise SceneError(f"{path}.pattern: use 'ring' or 'sphere', got {pattern!r}.")
    count = _int(f"{path}.count", t.get("count", 8), 1, MAX_LIGHTS)
    if count > room:
        raise SceneError(f"{path}.count: {count} lights here would make more than {MAX_LIGHTS} in "
                         f"the scene (each is a ground-truth render); at most {room} fit.")
    radius = _num(f"{path}.radius", t.get("radius", 80.0), lo=0.0, lo_open=True)
    prefix = _check_set_prefix(path, t, count)
    # Ring axis defaults to the camera's up-ish axis so that the ring sweeps front, side and back.
    axis = _normalize(f"{path}.axis", _vec(f"{path}.axis", t.get("axis", (0.0, 1.0, 0.0))))
    elev = math.radians(_num(f"{path}.elevation", t.get("elevation", 0.0), lo=-90.0, hi=90.0))
    phase = math.radians(_num(f"{path}.phase", t.get("phase", 0.0)))
    _vec(f"{path}.intensity", t.get("intensity", 1.0), nonneg=True, hi=MAX_INTENSITY)
    if typ == "spot":
        cut = _num(f"{path}.cutoff_angle", t.get("cutoff_angle", 20.0), lo=0.0, hi=90.0, lo_open=True)
        if "beam_width" in t:
            _num(f"{path}.beam_width", t["beam_width"], lo=0.0, hi=cut)
    if pattern == "ring":
        a, e1, e2 = _ring_basis(axis)
        # start the ring at the camera side, so light 0 is front light
        c = camera_dir - a * np.dot(camera_dir, a)
        if np.linalg.norm(c) > 1e-6:
            e1 = c / np.linalg.norm(c)
            e2 = np.cross(a, e1)
        dirs = []
        for i in range(count):
            phi = phase + 2.0 * math.pi * i / count
            horiz = math.cos(phi) * e1 + math.sin(phi) * e2
            dirs.append(math.cos(elev) * horiz + math.sin(elev) * a)
    else:
        k = np.arange(count) + 0.5
        z = 1.0 - 2.0 * k / count
        ang = math.pi * (1 + 5**0.5) * k
        r = np.sqrt(1 - z**2)
        dirs = list(np.stack([r * np.cos(ang), z, r * np.sin(ang)], 1))
    lights = []
    for i, d in enumerate(dirs):
        d = np.asarray(d) / np.linalg.norm(d)
        sub = {"type": typ, "name": f"{prefix}{i}", "intensity": t.get("intensity", 1.0)}
        if typ in ("point", "spot"):
            sub["position"] = list(centre + radius * d)
        if typ in ("spot", "directional"):
            sub["direction"] = list(-d)
        if typ == "spot":
            for k2 in ("cutoff_angle", "beam_width"):
                if k2 in t:
                    sub[k2] = t[k2]
        lights.append(_parse_light(f"{path}[{i}]", sub, sub["name"]))
    return lights


_TOP_KEYS = {"scene", "mesh", "material", "boundary", "camera", "lights", "light_sets", "split",
             "background", "solids", "backdrop"}


def scene_from_dict(spec: dict, *, base_dir: str | None = None, name: str | None = None) -> Scene:
    """Validate a scene specification (the parsed TOML) into a :class:`Scene`.

    Every field is type- and range-checked, and the sizes estimated, before the mesh and its
    atlas are built (the heavy part); checks that need the mesh (lights and camera inside it)
    follow the build.

    Raises:
        SceneError: naming the field and the fix.
    """
    _table("scene file", spec)
    spec = copy.deepcopy(spec)
    _check_keys("scene file", spec, _TOP_KEYS)
    head = spec.get("scene", {})
    _check_keys("scene", head, {"name", "description", "kind"})
    kind = head.get("kind", "object")
    if kind not in ("object", "fog"):
        raise SceneError(f"scene.kind: use 'object' or 'fog', got {kind!r}.")
    scene_name = name or _str("scene.name", head.get("name", "scene"))
    description = _str("scene.description", head.get("description", ""))
    if "mesh" not in spec:
        raise SceneError("mesh: a scene needs a [mesh] table (shape = ... or path = ...).")
    material = _parse_material(spec.get("material", {"preset": "skin1"}))

    bt = spec.get("boundary", {})
    _check_keys("boundary", bt, {"type", "eta", "roughness"})
    btype = bt.get("type", "index_matched")
    if btype not in ("index_matched", "rough_dielectric"):
        raise SceneError(f"boundary.type: use 'index_matched' or 'rough_dielectric', got {btype!r}.")
    beta = bt.get("eta")
    if beta is not None:
        beta = _num("boundary.eta", beta, lo=1.0, hi=_materials.ETA_MAX)
    rough = _num("boundary.roughness", bt.get("roughness", 0.3), lo=0.0, hi=1.0, lo_open=True)
    boundary = Boundary(btype, beta, rough)

    # ---- everything that does not need the mesh is checked before it is built --------------
    ct = spec.get("camera", {})
    _check_keys("camera", ct, {"origin", "target", "up", "fov", "resolution"})
    cam_origin = _vec("camera.origin", ct["origin"]) if "origin" in ct else None
    cam_target = _vec("camera.target", ct["target"]) if "target" in ct else None
    cam_up = _vec("camera.up", ct.get("up", (0.0, 1.0, 0.0)))
    fov = _num("camera.fov", ct.get("fov", 30.0), lo=0.0, hi=179.0, lo_open=True)
    resolution = _check_resolution("camera.resolution", ct.get("resolution", (64, 64)))

    light_specs = _tables("lights", spec.get("lights", []))
    set_specs = _tables("light_sets", spec.get("light_sets", []))
    lights: list[Light] = [_parse_light(f"lights[{i}]", lt, f"light{i}")
                           for i, lt in enumerate(light_specs)]
    n_planned = len(light_specs)
    for i, ls in enumerate(set_specs):
        count = _int(f"light_sets[{i}].count", ls.get("count", 8), 1, MAX_LIGHTS)
        _check_set_prefix(f"light_sets[{i}]", ls, count)
        n_planned += count
    if n_planned > MAX_LIGHTS:
        raise SceneError(f"lights: {n_planned} lights in all ([[lights]] and [[light_sets]]), the "
                         f"limit is {MAX_LIGHTS} (each is a ground-truth render); use fewer.")
    entries: list[tuple[str, str, str | None]] = [
        (f"lights[{i}].name", lt.name, None) for i, lt in enumerate(lights)]
    for i, ls in enumerate(set_specs):  # every field, placed around a stand-in centre
        got = _parse_light_set(f"light_sets[{i}]", ls, np.zeros(3), np.array([0.0, 0.0, 1.0]))
        entries += [(f"light_sets[{i}].name", lt.name, f"light_sets[{i}]") for lt in got]
    if not entries:
        raise SceneError("lights: a scene needs at least one light ([[lights]] or [[light_sets]]).")
    _check_unique_names(entries)
    names = [name for _, name, _ in entries]
    if cam_origin is not None and cam_target is not None:
        _check_view("camera", np.asarray(cam_target) - np.asarray(cam_origin), cam_up)

    st = spec.get("split", {})
    _check_keys("split", st, {"heldout", "heldout_every"})
    if "heldout" in st and "heldout_every" in st:
        raise SceneError("split: give either 'heldout' (names) or 'heldout_every' (a step), not both.")
    held_spec = st.get("heldout")
    if held_spec is not None:
        if isinstance(held_spec, str):
            raise SceneError(f"split.heldout: expected a list of light names, e.g. [\"{held_spec}\"], "
                             f"got the string {held_spec!r}.")
        if not isinstance(held_spec, list):
            raise SceneError(f"split.heldout: expected a list of light names, e.g. [\"ring2\"], got "
                             f"{held_spec!r}.")
        for j, h in enumerate(held_spec):
            if not isinstance(h, str):
                raise SceneError(f"split.heldout[{j}]: expected a light name (a string), got {h!r}; "
                                 f"quote it: \"{h}\".")
        rep = sorted({h for h in held_spec if held_spec.count(h) > 1})
        if rep:
            raise SceneError(f"split.heldout: {', '.join(map(repr, rep))} listed more than once; "
                             "name each held-out light once.")
    every = _int("split.heldout_every", st.get("heldout_every", 4), 0, MAX_LIGHTS)
    if held_spec is not None:
        held = list(held_spec)
        missing = [h for h in held if h not in names]
        if missing:
            raise SceneError(f"split.heldout: no light named {', '.join(missing)}; lights: {', '.join(names)}.")
    else:
        # every k-th light starting at index k//2 (so a front light stays in training)
        held = [names[i] for i in range(len(names)) if every and i % every == every // 2] if len(names) > 1 else []

    solid_specs = [_solid_fields(i, s) for i, s in enumerate(_tables("solids", spec.get("solids", [])))]
    bg = spec.get("background", {})
    _check_keys("background", bg, {"type", "radiance"})
    btyp = bg.get("type", "black")
    if btyp == "black":
        background = (0.0, 0.0, 0.0)
    elif btyp == "constant":
        background = _vec("background.radiance", bg.get("radiance", 0.1), nonneg=True)
    else:
        raise SceneError(f"background.type: use 'black' or 'constant', got {btyp!r}.")

    bd = spec.get("backdrop")
    if bd is not None:
        _check_keys("backdrop", bd, {"center", "size", "normal", "color0", "color1", "checks"})
        for k, n, kw in (("center", 3, {}), ("size", 2, {"positive": True}), ("normal", 3, {}),
                         ("color0", 3, {"nonneg": True}), ("color1", 3, {"nonneg": True})):
            if k in bd:
                _vec(f"backdrop.{k}", bd[k], n, **kw)
        if "checks" in bd:
            _int("backdrop.checks", bd["checks"], 1, 1024)
    elif kind == "fog":
        raise SceneError("backdrop: a fog scene needs a [backdrop] table behind the volume.")
    _mesh_fields("mesh", spec["mesh"])

    # ---- the mesh (size estimated and checked inside, before the atlas) ----------------------
    mesh, mesh_spec = _parse_mesh("mesh", spec["mesh"], base_dir)
    allow_open = bool(spec["mesh"].get("allow_open", False))

    centre, radius = mesh.bounding_sphere
    camera = Camera(
        origin=cam_origin if cam_origin is not None else tuple(float(x) for x in centre + np.array([0, 0, 6.0 * radius])),
        target=cam_target if cam_target is not None else tuple(float(x) for x in centre),
        up=cam_up, fov=fov, resolution=resolution,
    )
    view = np.asarray(camera.target) - np.asarray(camera.origin)
    _check_view("camera", view, camera.up)
    cam_dir = -view / np.linalg.norm(view)
    _check_camera_placement(kind, mesh, camera)

    for i, ls in enumerate(set_specs):
        lights += _parse_light_set(f"light_sets[{i}]", ls, centre, cam_dir, MAX_LIGHTS - len(lights))
    assert [lt.name for lt in lights] == names

    pos_lights = [lt for lt in lights if lt.type in ("point", "spot")]
    if pos_lights and mesh.watertight:
        inside = mesh.contains(np.array([lt.position for lt in pos_lights]))
        for lt, ins in zip(pos_lights, inside, strict=True):
            if ins:
                raise SceneError(f"lights: light {lt.name!r} at {list(lt.position)} mm is inside the "
                                 "object; move it outside the mesh.")

    solids = []
    for i, (sname, refl, s) in enumerate(solid_specs):
        smesh, _ = _parse_mesh(f"solids[{i}]", s, base_dir)
        if smesh.watertight and smesh.contains(np.array([camera.origin]))[0]:
            raise SceneError(f"camera.origin: {list(camera.origin)} mm is inside solids[{i}] "
                             f"({sname!r}), an opaque object; move the camera outside it.")
        solids.append(Solid(sname, smesh, refl, s))

    backdrop = None
    if "backdrop" in spec:
        b = spec["backdrop"]
        _check_keys("backdrop", b, {"center", "size", "normal", "color0", "color1", "checks"})
        backdrop = Backdrop(
            center=_vec("backdrop.center", b.get("center", (0, 0, -3 * radius))),
            size=_vec("backdrop.size", b.get("size", (8 * radius, 8 * radius)), 2, positive=True),
            normal=_normalize("backdrop.normal", _vec("backdrop.normal", b.get("normal", cam_dir))),
            color0=_vec("backdrop.color0", b.get("color0", (0.1, 0.1, 0.1)), nonneg=True),
            color1=_vec("backdrop.color1", b.get("color1", (0.8, 0.8, 0.8)), nonneg=True),
            checks=_int("backdrop.checks", b.get("checks", 8), 1, 1024),
        )
    if kind == "fog" and backdrop is None:
        raise SceneError("backdrop: a fog scene needs a [backdrop] table behind the volume.")

    return Scene(
        name=scene_name, description=description, kind=kind,
        mesh=mesh, mesh_spec=mesh_spec, material=material, boundary=boundary, camera=camera,
        lights=tuple(lights), heldout=tuple(held), background=background, solids=tuple(solids),
        backdrop=backdrop, allow_open=allow_open, spec=spec,
    )


def _check_view(path: str, view: np.ndarray, up) -> None:
    if np.linalg.norm(view) < 1e-9:
        raise SceneError(f"{path}.target: must differ from {path}.origin.")
    if np.linalg.norm(np.cross(view, up)) < 1e-9:
        raise SceneError(f"{path}.up: must not be parallel to the viewing direction.")


def _check_camera_placement(kind: str, mesh: _meshes.MeshData, camera: Camera):
    """An object scene's camera must be outside the (closed) object; a fog scene's may be inside
    the volume (the renderer starts its rays in the medium, see ``truth.mitsuba_scene``). The
    object must cover at least about a pixel, or the image says nothing."""
    origin = np.asarray(camera.origin, float)
    centre, radius = mesh.bounding_sphere
    if kind == "object" and mesh.watertight and mesh.contains(origin[None])[0]:
        out = centre + np.array([0.0, 0.0, 6.0 * radius])
        raise SceneError(
            f"camera.origin: {list(camera.origin)} mm is inside the object (bounding sphere: "
            f"centre {np.round(centre, 3).tolist()}, radius {radius:.3g} mm); move it outside, "
            f"e.g. origin = {np.round(out, 3).tolist()} (the default), or make it a fog scene "
            "(scene.kind = \"fog\") if the camera is meant to be in the medium.")
    dist = float(np.linalg.norm(origin - centre))
    if dist > radius:
        ang = 2.0 * math.degrees(math.asin(radius / dist))
        pixels = ang / (camera.fov / camera.resolution[0])
        if pixels < 1.0:
            raise SceneError(
                f"camera.origin: the object ({radius:.3g} mm in bounding radius, {dist:.3g} mm away) "
                f"covers {pixels:.2g} pixel across at fov {camera.fov:g}° and "
                f"{camera.resolution[0]} pixels; move the camera closer, narrow camera.fov or "
                "scale the mesh up (mesh.scale).")


def _preset_dir():
    return resources.files("difftrans") / "presets"


def preset_scenes() -> dict[str, str]:
    """Preset name -> path of its TOML file."""
    out = {}
    for entry in sorted(_preset_dir().iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".toml"):
            out[entry.name[:-5]] = str(entry)
    return out


def describe_presets() -> list[tuple[str, str]]:
    """(name, one-line description) of every preset scene."""
    rows = []
    for name, path in preset_scenes().items():
        with open(path, "rb") as f:
            head = tomllib.load(f).get("scene", {})
        rows.append((name, head.get("description", "")))
    return rows


def load_scene(scene: str, *, resolution: tuple[int, int] | None = None) -> Scene:
    """Load a preset by name or a TOML file by path.

    Args:
        scene: preset name (see ``difftrans scenes``) or path to a ``.toml`` file.
        resolution: optional (width, height) override of ``camera.resolution``.

    Raises:
        SceneError: unknown preset, unreadable file, or invalid content.
    """
    if isinstance(scene, os.PathLike):
        scene = os.fspath(scene)
    if not isinstance(scene, str) or not scene:
        raise SceneError(f"scene: expected a preset name or a path to a .toml file (a non-empty "
                         f"string), got {scene!r}.")
    presets = preset_scenes()
    if scene in presets:
        path, name = presets[scene], scene
    elif scene.endswith(".toml") or os.path.sep in scene:
        path, name = scene, None
        if not os.path.isfile(path):
            raise SceneError(f"scene: no such file {path!r}.")
    else:
        raise SceneError(f"scene: unknown preset {scene!r}; presets: {', '.join(presets)} "
                         "(or give a path to a .toml file).")
    try:
        with open(path, "rb") as f:
            spec = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene: {path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # tomllib decodes the bytes first: a binary file
        raise SceneError(f"scene: {path} is not a TOML text file (byte {exc.object[exc.start]:#04x} "
                         f"at offset {exc.start} is not UTF-8); give a scene .toml file (see "
                         "`difftrans scenes` for the presets).") from None
    except RecursionError:
        raise SceneError(f"scene: {path} nests its tables or arrays too deeply to parse; give a "
                         "scene .toml file (see `difftrans scenes` for the presets).") from None
    except OSError as exc:
        raise SceneError(f"scene: cannot read {path!r} ({exc.strerror or exc}); check the path "
                         "and its permissions.") from None
    sc = scene_from_dict(spec, base_dir=os.path.dirname(os.path.abspath(path)), name=name)
    if resolution is not None:
        sc = sc.with_resolution(*resolution)
    return sc
