"""The scene description: a declarative TOML file loaded into typed, validated objects.

Conventions: the world is measured in millimetres (mesh vertices after ``mesh.scale``, camera and
light positions); directions are unit 3-vectors in world space; angles in degrees in the file;
colours are linear RGB. Point and spot intensities are radiant intensity (W·sr⁻¹), directional
lights give irradiance (W·mm⁻²) on a plane facing them, environment radiance W·mm⁻²·sr⁻¹.

A scene is loaded once (:func:`load_scene`) into a frozen :class:`Scene`; every later stage keys its
cache on :meth:`Scene.hash` (without lights) plus :meth:`Light.hash`, so adding a light to a set
re-renders only that light. Validation errors are :class:`SceneError` and name the offending field.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources

import numpy as np

from . import materials as _materials
from . import meshes as _meshes

__all__ = [
    "SceneError", "Light", "Camera", "Boundary", "Solid", "Backdrop", "Scene",
    "load_scene", "scene_from_dict", "preset_scenes", "describe_presets",
]

SCENE_FORMAT = 1


class SceneError(ValueError):
    """A scene file is invalid; the message names the field and the fix."""


def _vec(path: str, value, n: int = 3, *, positive: bool = False, nonneg: bool = False) -> tuple:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise SceneError(f"{path}: expected {n} numbers, got {value!r}.") from None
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
    return tuple(float(x) for x in arr)


def _num(path: str, value, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SceneError(f"{path}: expected a finite number, got {value!r}.")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise SceneError(f"{path}: must be {'>' if lo_open else '>='} {lo}, got {value}.")
    if hi is not None and value > hi:
        raise SceneError(f"{path}: must be <= {hi}, got {value}.")
    return float(value)


def _normalize(path: str, v) -> tuple:
    a = np.asarray(v, float)
    n = np.linalg.norm(a)
    if n < 1e-12:
        raise SceneError(f"{path}: direction must be non-zero.")
    return tuple(float(x) for x in a / n)


def _check_keys(path: str, table: dict, allowed: set[str]):
    unknown = set(table) - allowed
    if unknown:
        raise SceneError(f"{path}: unknown field(s) {', '.join(sorted(unknown))}; "
                         f"allowed: {', '.join(sorted(allowed))}.")


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Light:
    """One light. ``type`` is ``point``, ``spot`` or ``directional``.

    Attributes:
        name: unique within the scene.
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
        raise KeyError(f"no light named {name!r}; lights: {[lt.name for lt in self.lights]}")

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
        lights = tuple(lights)
        names = [lt.name for lt in lights]
        held = tuple(heldout) if heldout is not None else tuple(h for h in self.heldout if h in names)
        return replace(self, lights=lights, heldout=held, spec=self.spec)

    def summary(self) -> str:
        w, h = self.resolution
        return (f"{self.name}: {self.kind} scene, mesh {self.mesh.source} "
                f"({len(self.mesh.faces)} faces, {'watertight' if self.mesh.watertight else 'OPEN'}), "
                f"material {self.material.name}, {self.boundary.type} boundary, {len(self.lights)} "
                f"lights ({len(self.heldout)} held out), {w}x{h} px")


# ---------------------------------------------------------------------------------------------
def _check_resolution(path, res) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in res)
    except (TypeError, ValueError):
        raise SceneError(f"{path}: expected [width, height], got {res!r}.") from None
    if w <= 0 or h <= 0 or w != res[0] or h != res[1]:
        raise SceneError(f"{path}: width and height must be positive integers, got {list(res)}.")
    if w * h > 4096 * 4096:
        raise SceneError(f"{path}: {w}x{h} is larger than 4096x4096.")
    return (w, h)


_MESH_KEYS = {"shape", "path", "scale", "translate", "uv", "atlas_resolution", "flat", "allow_open"}


def _parse_mesh(path: str, t: dict, base_dir: str | None) -> tuple[_meshes.MeshData, dict]:
    if not isinstance(t, dict):
        raise SceneError(f"{path}: expected a table.")
    if ("shape" in t) == ("path" in t):
        raise SceneError(f"{path}: give exactly one of 'shape' (built-in: "
                         f"{', '.join(_meshes.BUILTIN_SHAPES)}) or 'path' (OBJ/PLY/GLB/STL file).")
    scale = _num(f"{path}.scale", t.get("scale", 1.0), lo=0.0, lo_open=True)
    translate = _vec(f"{path}.translate", t.get("translate", (0, 0, 0)))
    uv = t.get("uv", "auto")
    res = int(_num(f"{path}.atlas_resolution", t.get("atlas_resolution", 512), lo=16))
    if "shape" in t:
        shape = t["shape"]
        params = {k: v for k, v in t.items() if k not in _MESH_KEYS}
        for k, v in params.items():
            if isinstance(v, list):
                params[k] = _vec(f"{path}.{k}", v, len(v), positive=True)
            else:
                num = _num(f"{path}.{k}", v, lo=0.0, lo_open=k != "amplitude")
                # whole numbers stay int: counts (subdivisions, sections) must not become floats
                params[k] = v if isinstance(v, int) else num
        try:
            tm = _meshes.builtin(shape, **params)
        except ValueError as exc:
            raise SceneError(f"{path}: {exc}") from None
        source = f"builtin:{shape}"
        flat = bool(t.get("flat", shape == "box"))
    else:
        extra = set(t) - _MESH_KEYS
        if extra:
            raise SceneError(f"{path}: unknown field(s) {', '.join(sorted(extra))} for a mesh file.")
        p = t["path"]
        if base_dir and not os.path.isabs(p):
            p = os.path.join(base_dir, p)
        try:
            tm = _meshes.load_mesh_file(p)
        except (FileNotFoundError, ValueError) as exc:
            raise SceneError(str(exc).replace("mesh.path", f"{path}.path")) from None
        source = p
        flat = bool(t.get("flat", False))
    try:
        mesh = _meshes.make_mesh(tm, source=source, scale=scale, translate=translate, uv_mode=uv,
                                 atlas_resolution=res, flat=flat)
    except ValueError as exc:
        raise SceneError(f"{path}: {exc}") from None
    return mesh, dict(t)


def _parse_material(t: dict) -> _materials.Material:
    _check_keys("material", t, {"preset", "sigma_a", "sigma_s_prime", "eta", "g", "name", "density"})
    density = _num("material.density", t.get("density", 1.0), lo=0.0, lo_open=True)
    try:
        if "preset" in t:
            if "sigma_a" in t or "sigma_s_prime" in t:
                raise SceneError("material: give either 'preset' or 'sigma_a'+'sigma_s_prime', not both.")
            base = _materials.preset(t["preset"])
            m = _materials.Material(
                t.get("name", base.name),
                sigma_a=tuple(x * density for x in base.sigma_a),
                sigma_s_prime=tuple(x * density for x in base.sigma_s_prime),
                eta=t.get("eta", base.eta), g=t.get("g", 0.0))
        else:
            if "sigma_a" not in t or "sigma_s_prime" not in t:
                raise SceneError("material: give 'preset' (a Jensen et al. 2001 name) or both "
                                 "'sigma_a' and 'sigma_s_prime' (RGB, mm⁻¹).")
            m = _materials.Material(
                t.get("name", "custom"),
                sigma_a=np.asarray(t["sigma_a"], float) * density,
                sigma_s_prime=np.asarray(t["sigma_s_prime"], float) * density,
                eta=t.get("eta", 1.3), g=t.get("g", 0.0))
    except KeyError as exc:
        raise SceneError(str(exc.args[0])) from None
    except ValueError as exc:
        if isinstance(exc, SceneError):
            raise
        raise SceneError(str(exc)) from None
    return m


def _parse_light(path: str, t: dict) -> Light:
    typ = t.get("type", "point")
    allowed = {"type", "name", "intensity", "position", "direction", "target",
               "cutoff_angle", "beam_width"}
    _check_keys(path, t, allowed)
    if typ not in ("point", "spot", "directional"):
        raise SceneError(f"{path}.type: unknown light type {typ!r}; use point, spot or directional.")
    intensity = _vec(f"{path}.intensity", t.get("intensity", 1.0), nonneg=True)
    kw: dict = {"name": str(t.get("name", "")), "type": typ, "intensity": intensity}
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


def _parse_light_set(path: str, t: dict, centre: np.ndarray, camera_dir: np.ndarray) -> list[Light]:
    allowed = {"type", "name", "pattern", "count", "radius", "axis", "elevation", "intensity",
               "phase", "cutoff_angle", "beam_width"}
    _check_keys(path, t, allowed)
    typ = t.get("type", "point")
    pattern = t.get("pattern", "ring")
    if pattern not in ("ring", "sphere"):
        raise SceneError(f"{path}.pattern: use 'ring' or 'sphere', got {pattern!r}.")
    count = t.get("count", 8)
    if not isinstance(count, int) or count < 1 or count > 1024:
        raise SceneError(f"{path}.count: a whole number from 1 to 1024, got {count!r}.")
    radius = _num(f"{path}.radius", t.get("radius", 80.0), lo=0.0, lo_open=True)
    prefix = str(t.get("name", "light"))
    # Ring axis defaults to the camera's up-ish axis so that the ring sweeps front, side and back.
    axis = _vec(f"{path}.axis", t.get("axis", (0.0, 1.0, 0.0)))
    elev = math.radians(_num(f"{path}.elevation", t.get("elevation", 0.0), lo=-90.0, hi=90.0))
    phase = math.radians(_num(f"{path}.phase", t.get("phase", 0.0)))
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
        lights.append(_parse_light(f"{path}[{i}]", sub))
    return lights


_TOP_KEYS = {"scene", "mesh", "material", "boundary", "camera", "lights", "light_sets", "split",
             "background", "solids", "backdrop"}


def scene_from_dict(spec: dict, *, base_dir: str | None = None, name: str | None = None) -> Scene:
    """Validate a scene specification (the parsed TOML) into a :class:`Scene`.

    Raises:
        SceneError: naming the field and the fix.
    """
    spec = copy.deepcopy(spec)
    _check_keys("scene file", spec, _TOP_KEYS)
    head = spec.get("scene", {})
    _check_keys("scene", head, {"name", "description", "kind"})
    kind = head.get("kind", "object")
    if kind not in ("object", "fog"):
        raise SceneError(f"scene.kind: use 'object' or 'fog', got {kind!r}.")
    if "mesh" not in spec:
        raise SceneError("mesh: a scene needs a [mesh] table (shape = ... or path = ...).")
    mesh, mesh_spec = _parse_mesh("mesh", spec["mesh"], base_dir)
    allow_open = bool(spec["mesh"].get("allow_open", False))
    material = _parse_material(spec.get("material", {"preset": "skin1"}))

    bt = spec.get("boundary", {})
    _check_keys("boundary", bt, {"type", "eta", "roughness"})
    btype = bt.get("type", "index_matched")
    if btype not in ("index_matched", "rough_dielectric"):
        raise SceneError(f"boundary.type: use 'index_matched' or 'rough_dielectric', got {btype!r}.")
    beta = bt.get("eta")
    if beta is not None:
        beta = _num("boundary.eta", beta, lo=1.0)
    rough = _num("boundary.roughness", bt.get("roughness", 0.3), lo=0.0, hi=1.0, lo_open=True)
    boundary = Boundary(btype, beta, rough)

    ct = spec.get("camera", {})
    _check_keys("camera", ct, {"origin", "target", "up", "fov", "resolution"})
    centre, radius = mesh.bounding_sphere
    camera = Camera(
        origin=_vec("camera.origin", ct.get("origin", tuple(centre + np.array([0, 0, 6.0 * radius])))),
        target=_vec("camera.target", ct.get("target", tuple(centre))),
        up=_vec("camera.up", ct.get("up", (0.0, 1.0, 0.0))),
        fov=_num("camera.fov", ct.get("fov", 30.0), lo=0.0, hi=179.0, lo_open=True),
        resolution=_check_resolution("camera.resolution", ct.get("resolution", (64, 64))),
    )
    view = np.asarray(camera.target) - np.asarray(camera.origin)
    if np.linalg.norm(view) < 1e-9:
        raise SceneError("camera.target: must differ from camera.origin.")
    if np.linalg.norm(np.cross(view, camera.up)) < 1e-9:
        raise SceneError("camera.up: must not be parallel to the viewing direction.")
    cam_dir = -view / np.linalg.norm(view)

    lights: list[Light] = []
    for i, lt in enumerate(spec.get("lights", [])):
        light = _parse_light(f"lights[{i}]", lt)
        if not light.name:
            light = replace(light, name=f"light{i}")
        lights.append(light)
    for i, ls in enumerate(spec.get("light_sets", [])):
        lights += _parse_light_set(f"light_sets[{i}]", ls, centre, cam_dir)
    if not lights:
        raise SceneError("lights: a scene needs at least one light ([[lights]] or [[light_sets]]).")
    names = [lt.name for lt in lights]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise SceneError(f"lights: names must be unique; repeated: {', '.join(sorted(dup))}.")

    pos_lights = [lt for lt in lights if lt.type in ("point", "spot")]
    if pos_lights and mesh.watertight:
        inside = mesh.contains(np.array([lt.position for lt in pos_lights]))
        for lt, ins in zip(pos_lights, inside, strict=True):
            if ins:
                raise SceneError(f"lights: light {lt.name!r} at {list(lt.position)} mm is inside the "
                                 "object; move it outside the mesh.")

    st = spec.get("split", {})
    _check_keys("split", st, {"heldout", "heldout_every"})
    if "heldout" in st:
        held = [str(h) for h in st["heldout"]]
        missing = [h for h in held if h not in names]
        if missing:
            raise SceneError(f"split.heldout: no light named {', '.join(missing)}; lights: {', '.join(names)}.")
    else:
        every = st.get("heldout_every", 4)
        if not isinstance(every, int) or every < 0:
            raise SceneError(f"split.heldout_every: a whole number >= 0, got {every!r}.")
        # every k-th light starting at index k//2 (so a front light stays in training)
        held = [names[i] for i in range(len(names)) if every and i % every == every // 2] if len(names) > 1 else []

    bg = spec.get("background", {})
    _check_keys("background", bg, {"type", "radiance"})
    btyp = bg.get("type", "black")
    if btyp == "black":
        background = (0.0, 0.0, 0.0)
    elif btyp == "constant":
        background = _vec("background.radiance", bg.get("radiance", 0.1), nonneg=True)
    else:
        raise SceneError(f"background.type: use 'black' or 'constant', got {btyp!r}.")

    solids = []
    for i, s in enumerate(spec.get("solids", [])):
        s = dict(s)
        refl = _vec(f"solids[{i}].reflectance", s.pop("reflectance", (0.8, 0.8, 0.8)), nonneg=True)
        if max(refl) > 1:
            raise SceneError(f"solids[{i}].reflectance: must be <= 1, got {list(refl)}.")
        sname = str(s.pop("name", f"solid{i}"))
        smesh, _ = _parse_mesh(f"solids[{i}]", s, base_dir)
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
            checks=int(_num("backdrop.checks", b.get("checks", 8), lo=1)),
        )
    if kind == "fog" and backdrop is None:
        raise SceneError("backdrop: a fog scene needs a [backdrop] table behind the volume.")

    return Scene(
        name=name or head.get("name", "scene"), description=head.get("description", ""), kind=kind,
        mesh=mesh, mesh_spec=mesh_spec, material=material, boundary=boundary, camera=camera,
        lights=tuple(lights), heldout=tuple(held), background=background, solids=tuple(solids),
        backdrop=backdrop, allow_open=allow_open, spec=spec,
    )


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
    sc = scene_from_dict(spec, base_dir=os.path.dirname(os.path.abspath(path)), name=name)
    if resolution is not None:
        sc = sc.with_resolution(*resolution)
    return sc
