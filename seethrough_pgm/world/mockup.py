"""The pipeline's output: a scene mockup, serialised in the ``seethrough.mockup`` schema.

A :class:`SceneMockup` is a ``seethrough.mockup`` v1 document of ``seethrough_pgm.schema`` (a
scene whose objects carry a ``score``) with extra per-object keys the pipeline knows:

- ``shape``: the template's shape parameters p (whitened PCA coefficients);
- ``box``: the ground-aligned 3D box ``[cx, cz, hx, hz, yaw, y_min, y_max]`` (see
  ``seethrough_pgm.world.boxes``), the one the metrics use. The schema's ``pose`` and
  ``dims`` describe this same box (the schema's model frame is centred on its box): ``pose =
  (cx, cz, yaw, s)``, ``dims = (2 hx, y_max - y_min, 2 hz) / s``, so a mockup rendered or
  scored through the plain schema is where its ``box`` is;
- ``template_pose``: the fitted template's own origin (what ``shape`` is relative to), where it
  differs from ``pose`` (the keypoint box is not centred on the template origin; about 1 cm);
- ``iteration``: the round of refined selection that selected it (1 = first selection);
- ``keypoints_3d``: the fitted template's keypoints in world coordinates (optional);
- ``energy``: its unary energy when selected (optional);

and extra top-level keys ``camera`` (a ``seethrough.camera`` document), ``image`` (source path)
and ``inference`` (configuration, per-iteration statistics and timings). Extra keys are
ignored by :func:`seethrough_pgm.schema.load_mockup`, so every mockup file also loads (and
renders, and evaluates) as a plain schema mockup; :meth:`SceneMockup.to_schema` converts.

Examples
--------
>>> import numpy as np
>>> from seethrough_pgm.world.schema import Pose
>>> o = MockupObject("chair", Pose(0.5, 3.0, 0.1, 1.0), (0.5, 0.9, 0.5), "four_leg-3", 0.9,
...                  shape=(0.1, -0.2), box=np.array([0.5, 3.0, 0.25, 0.25, 0.1, 0.0, 0.9]),
...                  iteration=1)
>>> m = SceneMockup((o,))
>>> SceneMockup.from_dict(m.to_dict()) == m
True
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from seethrough_pgm.atomic import write_text
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.scene_objects import SceneObjects
from seethrough_pgm.world.schema import (
    SCHEMA_VERSION,
    Mockup,
    Pose,
    SceneObject,
    SchemaError,
    check_schema_tag,
    load_json,
    read_array,
    read_float,
    read_int,
)

__all__ = ["MOCKUP_TAG", "MockupObject", "SceneMockup"]

MOCKUP_TAG = Mockup.TAG
#: Pose/dims within this of the box's (metres, radians) already describe it (JSON rounding).
_TOL = 1e-5


def _round(a: np.ndarray, nd: int = 6) -> list:
    return np.round(np.asarray(a, float), nd).tolist()


@dataclass(frozen=True, eq=False)
class MockupObject:
    """One selected object.

    Attributes
    ----------
    cls : str
        Object class.
    pose : Pose
        Floor pose ``(x, z, theta, s)``.
    dims : (float, float, float)
        Extent ``(width, height, depth)`` at scale 1 in the object frame (schema convention).
    model_id : str
        Nearest database model ("Selecting a 3D mesh").
    score : float
        Detection score in [0, 1]: the unary's clipped ratio ``|n*m| / |n*n|``.
    shape : tuple of float
        Template shape parameters p.
    box : array [7]
        Ground-aligned 3D box (see module docstring).
    iteration : int
        Selection round (1-based).
    keypoints_3d : array [K, 3] or None
        Fitted template keypoints in the world.
    energy : float or None
        Unary energy (with the context term) when selected.
    template_pose : Pose or None
        The fitted template's origin where it differs from ``pose``.

    Given a ``box``, ``pose`` (x, z, theta) and ``dims`` are set from it (the scale kept), and a
    given pose that differs is kept as ``template_pose``; without one the box is that of
    ``pose`` and ``dims``. Either way the schema box equals ``box``.
    """

    cls: str
    pose: Pose
    dims: tuple[float, float, float]
    model_id: str
    score: float
    shape: tuple[float, ...] = ()
    box: np.ndarray = field(default_factory=lambda: np.zeros(7))
    iteration: int = 1
    keypoints_3d: np.ndarray | None = None
    energy: float | None = None
    template_pose: Pose | None = None

    def __post_init__(self) -> None:
        b = np.asarray(self.box, float).reshape(-1)
        if b.shape != (7,):
            raise ValueError(f"MockupObject.box must have 7 numbers, got shape {b.shape}")
        p = self.pose
        s = float(p.s)
        if not np.any(b):  # no box given: the box of pose and dims
            w, h, d = (float(v) for v in self.dims)
            b = np.array([p.x, p.z, s * w / 2, s * d / 2, p.theta, 0.0, s * h])
        else:  # pose and dims from the box, so both describe one box
            dims = (2 * b[2] / s, (b[6] - b[5]) / s, 2 * b[3] / s)
            # within the files' 6-decimal rounding they agree already (a saved mockup reloaded)
            moved = not np.allclose([p.x, p.z, p.theta], [b[0], b[1], b[4]], rtol=0, atol=_TOL)
            if moved and self.template_pose is None:
                object.__setattr__(self, "template_pose", p)
            if moved:
                object.__setattr__(self, "pose", Pose(float(b[0]), float(b[1]), float(b[4]), s))
            if moved or not np.allclose(self.dims, dims, rtol=0, atol=_TOL):
                object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "box", b)
        object.__setattr__(self, "shape", tuple(float(v) for v in self.shape))
        object.__setattr__(self, "dims", tuple(float(v) for v in self.dims))
        if self.keypoints_3d is not None:
            object.__setattr__(self, "keypoints_3d", np.asarray(self.keypoints_3d, float).reshape(-1, 3))
        if int(self.iteration) < 1:
            raise ValueError(f"MockupObject.iteration must be >= 1, got {self.iteration}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MockupObject):
            return NotImplemented
        return json.dumps(self.to_dict(), sort_keys=True) == json.dumps(other.to_dict(), sort_keys=True)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "class": self.cls,
            "model_id": self.model_id,
            "style": "",
            "pose": {k: round(float(v), 6) for k, v in self.pose.to_dict().items()},
            "dims": _round(self.dims),
            "score": round(float(self.score), 6),
            "shape": _round(self.shape),
            "box": _round(self.box),
            "iteration": int(self.iteration),
        }
        if self.keypoints_3d is not None:
            d["keypoints_3d"] = _round(self.keypoints_3d, 5)
        if self.energy is not None:
            d["energy"] = round(float(self.energy), 6)
        if self.template_pose is not None:
            d["template_pose"] = {k: round(float(v), 6) for k, v in self.template_pose.to_dict().items()}
        return d

    @classmethod
    def from_dict(cls, d: Any, where: str = "object") -> MockupObject:
        base = SceneObject.from_dict(d, where, need_score=True)
        shape = read_array(d, "shape", where, (-1,)) if "shape" in d else np.zeros(0)
        box = read_array(d, "box", where, (7,))
        kp = read_array(d, "keypoints_3d", where, (-1, 3)) if d.get("keypoints_3d") is not None else None
        return cls(
            cls=base.cls, pose=base.pose, dims=base.dims, model_id=base.model_id,
            score=float(base.score), shape=tuple(shape), box=box,
            iteration=read_int(d, "iteration", where, minimum=1),
            keypoints_3d=kp,
            energy=read_float(d, "energy", where) if "energy" in d else None,
            template_pose=Pose.from_dict(d["template_pose"], f"{where}.template_pose")
            if d.get("template_pose") is not None else None,
        )

    def to_scene_object(self) -> SceneObject:
        return SceneObject(cls=self.cls, pose=self.pose, dims=self.dims, model_id=self.model_id,
                           score=float(self.score))


@dataclass(frozen=True, eq=False)
class SceneMockup:
    """The objects SeeThrough places in one image (see the module docstring for the JSON).

    Attributes
    ----------
    objects : tuple of MockupObject
    camera : Camera or None
        The camera used.
    image : str
        Source image path or name.
    inference : dict
        Free-form record of the run (config, per-iteration counts, timings); JSON-ready.
    """

    objects: tuple[MockupObject, ...] = ()
    camera: Any = None
    image: str = ""
    inference: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects", tuple(self.objects))

    def __len__(self) -> int:
        return len(self.objects)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SceneMockup):
            return NotImplemented
        return json.dumps(self.to_dict(), sort_keys=True) == json.dumps(other.to_dict(), sort_keys=True)

    def of_class(self, cls: str) -> tuple[MockupObject, ...]:
        return tuple(o for o in self.objects if o.cls == cls)

    def count(self, cls: str | None = None) -> int:
        return len(self.objects if cls is None else self.of_class(cls))

    @property
    def boxes(self) -> np.ndarray:
        """``[N, 7]`` boxes of all objects."""
        return np.array([o.box for o in self.objects], float).reshape(-1, 7)

    @property
    def poses(self) -> np.ndarray:
        """``[N, 4]`` of ``(x, z, theta, s)``."""
        return np.array([o.pose.as_array() for o in self.objects], float).reshape(-1, 4)

    def with_objects(self, objects) -> SceneMockup:
        return replace(self, objects=tuple(objects))

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": MOCKUP_TAG,
            "version": SCHEMA_VERSION,
            "layout": "",
            "seed": None,
            "room": None,
            "image": self.image,
            "camera": None if self.camera is None else self.camera.to_dict(),
            "inference": self.inference,
            "objects": [o.to_dict() for o in self.objects],
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "mockup") -> SceneMockup:
        check_schema_tag(d, MOCKUP_TAG, where)
        objs = d.get("objects")
        if not isinstance(objs, list):
            raise SchemaError(f"{where}.objects: expected a list")
        cam = None
        if d.get("camera") is not None:
            cam = Camera.from_dict(d["camera"], f"{where}.camera")
        inf = d.get("inference", {})
        if not isinstance(inf, dict):
            raise SchemaError(f"{where}.inference: expected an object")
        return cls(
            objects=tuple(MockupObject.from_dict(o, f"{where}.objects[{i}]") for i, o in enumerate(objs)),
            camera=cam, image=str(d.get("image", "")), inference=inf,
        )

    def save(self, path: str | Path) -> None:
        """Write JSON (NaN-free, stable key order), atomically. What :meth:`load` would refuse
        (an object beyond the schema's limits, say) is a ``SchemaError`` here, naming the
        field, and nothing is written."""
        d = self.to_dict()
        type(self).from_dict(d)  # the file must read back
        write_text(path, json.dumps(d, indent=1, sort_keys=True, allow_nan=False) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> SceneMockup:
        """Read and validate; errors name the offending field."""
        return cls.from_dict(load_json(path))

    def to_schema(self) -> Mockup:
        """The plain schema mockup (renders and evaluates as a scene)."""
        return Mockup(objects=tuple(o.to_scene_object() for o in self.objects))

    def scene_objects(self):
        """For the metrics: ``evaluation.SceneObjects`` of this mockup."""
        return SceneObjects(self.boxes, self.poses[:, 2], tuple(o.cls for o in self.objects))

    def summary(self) -> str:
        """One line: counts per class and per iteration."""
        if not self.objects:
            return "0 objects"
        parts = []
        for c in sorted({o.cls for o in self.objects}):
            objs = self.of_class(c)
            its = sorted({o.iteration for o in objs})
            per = ", ".join(f"{sum(o.iteration == i for o in objs)} in round {i}" for i in its)
            parts.append(f"{len(objs)} {c}{'s' if len(objs) != 1 else ''} ({per})")
        return "; ".join(parts)
