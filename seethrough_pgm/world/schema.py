"""One versioned schema family: scene, per-image annotation and mockup (scene + scores).

Every document is a JSON object with a ``schema`` tag and an integer ``version``:

- ``seethrough.scene`` v1: a room and objects (class, pose, dimensions, model id, style).
- ``seethrough.camera`` v1: see :class:`seethrough_pgm.camera.Camera`.
- ``seethrough.annotation`` v1: scene + camera + per-object image ground truth (2D keypoints
  with visibility flags, amodal and visible boxes, occlusion measure and bin).
- ``seethrough.mockup`` v1: a scene whose objects carry a ``score`` (what the pipeline
  outputs); it renders and evaluates exactly as a scene.

Loading validates everything and raises :class:`SchemaError` with the dotted path of the
offending field (``scene.objects[3].pose.theta: expected a finite number, got 'a'``).
``docs/schema.md`` has a worked example of each document.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.geometry import object_to_world
from seethrough_pgm.world.readers import (
    SCHEMA_VERSION,
    SchemaError,
    _get,
    check_schema_tag,
    read_array,
    read_float,
    read_int,
    read_str,
)

__all__ = [
    "SCHEMA_VERSION",
    "MAX_SCENE_OBJECTS",
    "MAX_COORD_M",
    "MAX_SCALE",
    "MAX_JSON_BYTES",
    "VISIBILITY_FLAGS",
    "SchemaError",
    "Pose",
    "Room",
    "SceneObject",
    "Scene",
    "Mockup",
    "ObjectAnnotation",
    "Annotation",
    "load_json",
    "save_json",
    "load_scene",
    "load_camera",
    "load_annotation",
    "load_mockup",
    "check_schema_tag",
    "read_array",
    "read_float",
    "read_int",
    "read_str",
]

#: Keypoint flags in annotations: visible (passes the depth test), occluded (inside the image
#: but behind something), outside (projects outside the image or behind the camera).
VISIBILITY_FLAGS = ("visible", "occluded", "outside")
#: Most objects a scene may hold: the renderer's annotation pass is quadratic in the count
#: (320x240: 100 objects 0.6 s, 256 about 2.5 s, 500 8 s, 1000 27 s).
MAX_SCENE_OBJECTS = 256
#: Largest floor coordinate (|x|, |z|, room bounds) and object size (dims, room height), metres.
MAX_COORD_M = 1000.0
#: Largest object scale ``s``.
MAX_SCALE = 100.0
#: Largest JSON document read (bytes): a scene at the object cap is well under 1 MB.
MAX_JSON_BYTES = 64 * 1024 * 1024

# File signatures of the image formats users pass where JSON belongs.
_IMAGE_MAGIC = {b"\x89PNG": "a PNG image", b"\xff\xd8\xff": "a JPEG image", b"GIF8": "a GIF image",
                b"BM": "a BMP image", b"II*\x00": "a TIFF image", b"MM\x00*": "a TIFF image",
                b"RIFF": "a RIFF (WebP) file", b"PK\x03\x04": "a zip archive"}


# ------------------------------------------------------------------ scene
@dataclass(frozen=True)
class Pose:
    """Floor pose: ``X = R_y(theta) @ (s * k) + [x, 0, z]`` (theta in radians)."""

    x: float
    z: float
    theta: float
    s: float = 1.0

    def to_dict(self) -> dict[str, float]:
        """JSON-ready dict (the inverse of ``from_dict``)."""
        return {"x": self.x, "z": self.z, "theta": self.theta, "s": self.s}

    @classmethod
    def from_dict(cls, d: Any, where: str = "pose") -> Pose:
        """Validate and build from a dict; :class:`SchemaError` names the field under ``where``."""
        return cls(
            x=read_float(d, "x", where, absmax=MAX_COORD_M),
            z=read_float(d, "z", where, absmax=MAX_COORD_M),
            theta=read_float(d, "theta", where, absmax=1e6),
            s=read_float(d, "s", where, positive=True, default=1.0, absmax=MAX_SCALE),
        )

    def as_array(self) -> np.ndarray:
        """``[x, z, theta, s]``."""
        return np.array([self.x, self.z, self.theta, self.s])


@dataclass(frozen=True)
class Room:
    """An axis-aligned room: floor rectangle ``[x_min, x_max] x [z_min, z_max]``, wall height."""

    x_min: float
    x_max: float
    z_min: float
    z_max: float
    height: float = 2.8

    def to_dict(self) -> dict[str, float]:
        """JSON-ready dict (the inverse of ``from_dict``)."""
        return {"x_min": self.x_min, "x_max": self.x_max, "z_min": self.z_min,
                "z_max": self.z_max, "height": self.height}

    @classmethod
    def from_dict(cls, d: Any, where: str = "room") -> Room:
        """Validate and build from a dict; :class:`SchemaError` names the field under ``where``."""
        r = cls(*(read_float(d, k, where, absmax=MAX_COORD_M) for k in ("x_min", "x_max", "z_min", "z_max")),
                height=read_float(d, "height", where, positive=True, default=2.8, absmax=MAX_COORD_M))
        if r.x_max <= r.x_min:
            raise SchemaError(f"{where}.x_max: must exceed x_min ({r.x_min}), got {r.x_max}")
        if r.z_max <= r.z_min:
            raise SchemaError(f"{where}.z_max: must exceed z_min ({r.z_min}), got {r.z_max}")
        return r


@dataclass(frozen=True)
class SceneObject:
    """One object in a scene.

    Attributes
    ----------
    cls : str
        Class name (``chair``, ``table``, ``sofa``, ``plant``, ``partition``).
    pose : Pose
        Floor pose.
    dims : tuple of float
        Model extent ``(width x, height y, depth z)`` in metres at scale 1, in the object frame.
    model_id : str
        Regenerates the mesh: ``seethrough_pgm.synth.models.model_from_id``.
    style : str
        Model style (``four_leg``, ``office``, ...).
    score : float or None
        Detection score (mockups only).
    """

    cls: str
    pose: Pose
    dims: tuple[float, float, float]
    model_id: str
    style: str = ""
    score: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the inverse of ``from_dict``)."""
        d: dict[str, Any] = {
            "class": self.cls,
            "model_id": self.model_id,
            "style": self.style,
            "pose": self.pose.to_dict(),
            "dims": [float(v) for v in self.dims],
        }
        if self.score is not None:
            d["score"] = self.score
        return d

    @classmethod
    def from_dict(cls, d: Any, where: str = "object", need_score: bool = False) -> SceneObject:
        """Validate and build from a dict; :class:`SchemaError` names the field under ``where``."""
        c = read_str(d, "class", where)
        dims = read_array(d, "dims", where, (3,))
        if np.any(dims <= 0) or np.any(dims > MAX_COORD_M):
            raise SchemaError(f"{where}.dims: entries must lie in (0, {MAX_COORD_M:g}] m, "
                              f"got {dims.tolist()}")
        score = None
        if need_score or (isinstance(d, dict) and "score" in d):
            score = read_float(d, "score", where)
        return cls(
            cls=c,
            pose=Pose.from_dict(_get(d, "pose", where), f"{where}.pose"),
            dims=tuple(float(v) for v in dims),
            model_id=read_str(d, "model_id", where),
            style=read_str(d, "style", where, default=""),
            score=score,
        )

    def box3d(self) -> np.ndarray:
        """World corners ``[8, 3]`` of the oriented 3D box (floor-standing, centred in x/z)."""
        w, h, dp = self.dims
        c = np.array([[sx * w / 2, y * h, sz * dp / 2] for y in (0, 1) for sz in (-1, 1)
                      for sx in (-1, 1)])
        p = self.pose
        return object_to_world(c, p.x, p.z, p.theta, p.s)

    def footprint(self) -> np.ndarray:
        """World floor corners ``[4, 2]`` (x, z) of the oriented box, counter-clockwise from above."""
        return self.box3d()[[0, 1, 3, 2]][:, [0, 2]]


@dataclass(frozen=True)
class Scene:
    """A layout: objects on the floor of an optional room.

    Attributes
    ----------
    objects : tuple of SceneObject
    room : Room or None
    layout : str
        Arrangement family that produced it (``dining``, ``rows``, ``desks``, ...).
    seed : int or None
        Seed that produced it, for provenance.
    """

    objects: tuple[SceneObject, ...]
    room: Room | None = None
    layout: str = ""
    seed: int | None = None

    TAG = "seethrough.scene"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the inverse of ``from_dict``)."""
        return {
            "schema": self.TAG,
            "version": SCHEMA_VERSION,
            "layout": self.layout,
            "seed": self.seed,
            "room": None if self.room is None else self.room.to_dict(),
            "objects": [o.to_dict() for o in self.objects],
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "scene", tag: str | None = None,
                  need_score: bool = False) -> Scene:
        """Validate and build from a dict; :class:`SchemaError` names the field under ``where``."""
        check_schema_tag(d, tag or cls.TAG, where)
        objs = _get(d, "objects", where)
        if not isinstance(objs, list):
            raise SchemaError(f"{where}.objects: expected a list, got {type(objs).__name__}")
        if len(objs) > MAX_SCENE_OBJECTS:
            raise SchemaError(f"{where}.objects: {len(objs)} objects; at most {MAX_SCENE_OBJECTS} "
                              "are accepted (rendering and inference cost grow with the square)")
        room = d.get("room")
        seed = d.get("seed")
        if seed is not None:
            seed = read_int(d, "seed", where)
        return cls(
            objects=tuple(SceneObject.from_dict(o, f"{where}.objects[{i}]", need_score)
                          for i, o in enumerate(objs)),
            room=None if room is None else Room.from_dict(room, f"{where}.room"),
            layout=read_str(d, "layout", where, default=""),
            seed=seed,
        )

    def of_class(self, cls: str) -> tuple[SceneObject, ...]:
        """Objects of one class."""
        return tuple(o for o in self.objects if o.cls == cls)

    def poses(self, cls: str | None = None) -> np.ndarray:
        """``[n, 4]`` array of ``(x, z, theta, s)``, optionally for one class."""
        objs = self.objects if cls is None else self.of_class(cls)
        return np.array([o.pose.as_array() for o in objs]).reshape(-1, 4)


@dataclass(frozen=True)
class Mockup(Scene):
    """A scene whose objects each carry a ``score`` (the pipeline's output)."""

    TAG = "seethrough.mockup"

    @classmethod
    def from_dict(cls, d: Any, where: str = "mockup", tag: str | None = None,
                  need_score: bool = True) -> Mockup:
        """Validate and build from a dict; :class:`SchemaError` names the field under ``where``."""
        s = Scene.from_dict(d, where, tag=cls.TAG, need_score=True)
        return cls(objects=s.objects, room=s.room, layout=s.layout, seed=s.seed)

    @classmethod
    def from_scene(cls, scene: Scene, scores: Any) -> Mockup:
        """Attach one score per object."""
        scores = list(scores)
        if len(scores) != len(scene.objects):
            raise ValueError(f"scores: need {len(scene.objects)} values, got {len(scores)}")
        objs = tuple(replace(o, score=float(sc)) for o, sc in zip(scene.objects, scores, strict=True))
        return cls(objects=objs, room=scene.room, layout=scene.layout, seed=scene.seed)

    @property
    def scores(self) -> np.ndarray:
        return np.array([o.score for o in self.objects], float)

    def to_scene(self) -> Scene:
        """The scene without the scores."""
        return Scene(tuple(replace(o, score=None) for o in self.objects), self.room,
                     self.layout, self.seed)


# ------------------------------------------------------------------ annotation
_OBJECT_ANNOTATION_KEYS = frozenset({
    "index", "keypoint_names", "keypoints_3d", "keypoints_2d", "visibility", "box_amodal",
    "box_visible", "visible_fraction", "pixels", "occlusion", "occlusion_bin"})


@dataclass(frozen=True)
class ObjectAnnotation:
    """Image ground truth of one scene object (index ``index`` into ``scene.objects``).

    Attributes
    ----------
    keypoint_names : tuple of str
        Names of the class's keypoints (empty for classes without keypoints).
    keypoints_3d : array [K, 3]
        World coordinates.
    keypoints_2d : array [K, 2]
        Pixel coordinates (NaN behind the camera).
    visibility : tuple of str
        One of :data:`VISIBILITY_FLAGS` per keypoint.
    box_amodal, box_visible : tuple (x0, y0, x1, y1) or None
        Projected full object box (clipped to nothing) and tight box of its visible pixels
        (None when no pixel is visible).
    visible_fraction : float
        Visible pixels / pixels the object would cover alone (inside the image).
    occlusion : float
        The paper's measure (mean number of other objects along grid rays through the box).
    occlusion_bin : str
        ``low``, ``medium`` or ``heavy`` (``seethrough_pgm.synth.occlusion.BINS``).
    pixels : int
        Visible pixels of the object in the instance mask.
    extras : dict
        Further JSON-ready keys (the renderer adds ``pixels_alone`` and ``in_view``).
    """

    index: int
    keypoint_names: tuple[str, ...]
    keypoints_3d: np.ndarray
    keypoints_2d: np.ndarray
    visibility: tuple[str, ...]
    box_amodal: tuple[float, float, float, float] | None
    box_visible: tuple[float, float, float, float] | None
    visible_fraction: float
    occlusion: float
    occlusion_bin: str
    pixels: int = 0
    extras: dict = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the inverse of ``from_dict``)."""
        def arr(a):
            return [[None if not np.isfinite(v) else round(float(v), 4) for v in row] for row in a]

        return {
            "index": self.index,
            "keypoint_names": list(self.keypoint_names),
            "keypoints_3d": arr(self.keypoints_3d),
            "keypoints_2d": arr(self.keypoints_2d),
            "visibility": list(self.visibility),
            "box_amodal": None if self.box_amodal is None else [round(float(v), 3) for v in self.box_amodal],
            "box_visible": None if self.box_visible is None else [round(float(v), 3) for v in self.box_visible],
            "visible_fraction": round(float(self.visible_fraction), 5),
            "pixels": int(self.pixels),
            "occlusion": round(float(self.occlusion), 5),
            "occlusion_bin": self.occlusion_bin,
            **self.extras,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str) -> ObjectAnnotation:
        """Validate and build from a dict; :class:`SchemaError` names the field under ``where``."""
        names = _get(d, "keypoint_names", where)
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise SchemaError(f"{where}.keypoint_names: expected a list of strings")
        k = len(names)

        def pts(key, dim):
            v = _get(d, key, where)
            if not isinstance(v, list) or len(v) != k:
                raise SchemaError(f"{where}.{key}: expected {k} points")
            try:
                a = np.array([[np.nan if x is None else float(x) for x in row] for row in v],
                             float).reshape(k, dim)
            except (TypeError, ValueError):
                raise SchemaError(f"{where}.{key}: expected {k} points of {dim} numbers") from None
            return a

        vis = _get(d, "visibility", where)
        if not isinstance(vis, list) or len(vis) != k:
            raise SchemaError(f"{where}.visibility: expected {k} flags")
        for i, f in enumerate(vis):
            if f not in VISIBILITY_FLAGS:
                raise SchemaError(f"{where}.visibility[{i}]: expected one of {list(VISIBILITY_FLAGS)}, got {f!r}")

        def box(key):
            v = _get(d, key, where)
            if v is None:
                return None
            a = read_array(d, key, where, (4,))
            if a[2] < a[0] or a[3] < a[1]:
                raise SchemaError(f"{where}.{key}: expected (x0, y0, x1, y1) with x1 >= x0, y1 >= y0")
            return tuple(float(x) for x in a)

        return cls(
            index=read_int(d, "index", where, minimum=0),
            keypoint_names=tuple(names),
            keypoints_3d=pts("keypoints_3d", 3),
            keypoints_2d=pts("keypoints_2d", 2),
            visibility=tuple(vis),
            box_amodal=box("box_amodal"),
            box_visible=box("box_visible"),
            visible_fraction=read_float(d, "visible_fraction", where, minimum=0.0),
            occlusion=read_float(d, "occlusion", where, minimum=0.0),
            occlusion_bin=read_str(d, "occlusion_bin", where, choices=("low", "medium", "heavy")),
            pixels=read_int(d, "pixels", where, minimum=0, default=0),
            extras={k: v for k, v in d.items() if k not in _OBJECT_ANNOTATION_KEYS},
        )

    @property
    def visible_mask(self) -> np.ndarray:
        """Boolean ``[K]``: keypoint passes the depth test."""
        return np.array([v == "visible" for v in self.visibility], bool)


@dataclass(frozen=True)
class Annotation:
    """Per-image ground truth: scene + camera + one :class:`ObjectAnnotation` per object."""

    scene: Scene
    camera: Camera
    objects: tuple[ObjectAnnotation, ...]
    image: str = ""
    seed: int | None = None
    extras: dict = field(default_factory=dict)

    TAG = "seethrough.annotation"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the inverse of ``from_dict``)."""
        d = {
            "schema": self.TAG,
            "version": SCHEMA_VERSION,
            "image": self.image,
            "seed": self.seed,
            "camera": self.camera.to_dict(),
            "scene": self.scene.to_dict(),
            "objects": [o.to_dict() for o in self.objects],
        }
        d.update(self.extras)
        return d

    @classmethod
    def from_dict(cls, d: Any, where: str = "annotation") -> Annotation:
        """Validate and build from a dict; :class:`SchemaError` names the field under ``where``."""
        check_schema_tag(d, cls.TAG, where)
        scene = Scene.from_dict(_get(d, "scene", where), f"{where}.scene")
        cam = Camera.from_dict(_get(d, "camera", where), f"{where}.camera")
        objs = _get(d, "objects", where)
        if not isinstance(objs, list):
            raise SchemaError(f"{where}.objects: expected a list")
        anns = tuple(ObjectAnnotation.from_dict(o, f"{where}.objects[{i}]") for i, o in enumerate(objs))
        for i, a in enumerate(anns):
            if a.index >= len(scene.objects):
                raise SchemaError(f"{where}.objects[{i}].index: {a.index} is not an object of the scene "
                                  f"({len(scene.objects)} objects)")
        seed = d.get("seed")
        known = {"schema", "version", "image", "seed", "camera", "scene", "objects"}
        return cls(scene=scene, camera=cam, objects=anns,
                   image=read_str(d, "image", where, default=""),
                   seed=None if seed is None else read_int(d, "seed", where),
                   extras={k: v for k, v in d.items() if k not in known})

    def for_class(self, cls: str) -> list[ObjectAnnotation]:
        """Annotations of objects of one class."""
        return [a for a in self.objects if self.scene.objects[a.index].cls == cls]


# ------------------------------------------------------------------ files
def load_json(path: str | Path) -> Any:
    """Read JSON, turning syntax errors into :class:`SchemaError` naming the file and line.

    Files larger than :data:`MAX_JSON_BYTES`, binary files (an image where JSON belongs) and
    documents nested too deeply for the parser are refused the same way.
    """
    p = Path(path)
    try:
        if p.is_dir():
            raise SchemaError(f"{p}: is a folder, not a JSON file")
        size = p.stat().st_size
        if size > MAX_JSON_BYTES:
            raise SchemaError(f"{p}: {size / 2**20:.0f} MiB; JSON documents may be at most "
                              f"{MAX_JSON_BYTES // 2**20} MiB")
        raw = p.read_bytes()
    except OSError as exc:
        raise SchemaError(f"{p}: cannot read ({exc.strerror or exc})") from None
    kind = next((k for m, k in _IMAGE_MAGIC.items() if raw.startswith(m)), None)
    if kind is not None:
        raise SchemaError(f"{p}: is {kind}, not a JSON document")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SchemaError(f"{p}: not a JSON text file (byte {exc.start} is not UTF-8)") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SchemaError(f"{p}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise SchemaError(f"{p}: JSON nested too deeply") from None
    except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
        raise SchemaError(f"{p}: invalid JSON ({exc})") from None


def save_json(obj: Any, path: str | Path) -> None:
    """Write a document (anything with ``to_dict`` or a plain dict) as stable, sorted JSON."""
    d = obj.to_dict() if hasattr(obj, "to_dict") else obj
    Path(path).write_text(json.dumps(d, indent=1, sort_keys=True, allow_nan=False) + "\n")


def load_scene(path: str | Path) -> Scene:
    """Load a scene (a mockup loads as a scene too, scores kept)."""
    d = load_json(path)
    if isinstance(d, dict) and d.get("schema") == Mockup.TAG:
        return Mockup.from_dict(d)
    if isinstance(d, dict) and d.get("schema") == Annotation.TAG:
        return Scene.from_dict(_get(d, "scene", "annotation"), "annotation.scene")
    return Scene.from_dict(d)


def load_camera(path: str | Path):
    """Load a camera document (or the camera of an annotation)."""
    d = load_json(path)
    if isinstance(d, dict) and d.get("schema") == Annotation.TAG:
        return Camera.from_dict(_get(d, "camera", "annotation"), "annotation.camera")
    return Camera.from_dict(d)


def load_annotation(path: str | Path) -> Annotation:
    """Load and validate an annotation."""
    return Annotation.from_dict(load_json(path))


def load_mockup(path: str | Path) -> Mockup:
    """Load and validate a mockup."""
    return Mockup.from_dict(load_json(path))
