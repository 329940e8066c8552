"""The mockup as one 3D mesh (paper: "Selecting a 3D mesh").

Each object's nearest database model (``model_id``) is rebuilt with
``seethrough_pgm.objects.models.model_from_id``, deformed so that its keypoints follow the fitted
template's (a per-axis scale and offset fitted by least squares from the model's keypoints to
the object's fitted keypoints in the object frame, so no shear), and placed with the object's
pose. Objects whose model cannot be rebuilt (e.g. a ShapeNet id) become their 3D box. All parts
are concatenated into one ``trimesh.Trimesh`` and written as OBJ or GLB (by suffix).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from seethrough_pgm.objects.models import model_from_id
from seethrough_pgm.world.boxes import box_corners_3d
from seethrough_pgm.world.geometry import object_to_world, world_to_object

__all__ = ["deform_to_keypoints", "mockup_mesh", "export_mesh"]


def deform_to_keypoints(vertices: np.ndarray, model_kp: np.ndarray, target_kp: np.ndarray) -> np.ndarray:
    """Per-axis affine map (scale, offset) taking ``model_kp`` to ``target_kp``, applied to vertices."""
    V = np.asarray(vertices, float).copy()
    for a in range(3):
        x, y = model_kp[:, a], target_kp[:, a]
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() >= 2 and np.ptp(x[ok]) > 1e-6:
            A = np.stack([x[ok], np.ones(ok.sum())], 1)
            (s, b), *_ = np.linalg.lstsq(A, y[ok], rcond=None)
            s = float(np.clip(s, 0.5, 2.0)) if s > 0 else 1.0
            b = float(np.mean(y[ok] - s * x[ok]))
        else:
            s, b = 1.0, float(np.nanmean(y - x)) if ok.any() else 0.0
        V[:, a] = s * V[:, a] + b
    return V


def _box_mesh(box: np.ndarray):
    import trimesh

    c = box_corners_3d(box[None])[0]
    faces = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                      [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    return trimesh.Trimesh(c, faces, process=False)


def mockup_mesh(mockup, keypoint_names: dict | None = None):
    """One ``trimesh.Trimesh`` of the whole mockup (empty mesh for an empty mockup)."""
    import trimesh

    parts = []
    for o in mockup.objects:
        mesh = None
        try:
            m = model_from_id(o.model_id)
        except Exception:  # noqa: BLE001 - any id the generator cannot rebuild becomes a box
            m = None
        if m is not None:
            V = np.asarray(m.vertices, float)
            names = (keypoint_names or {}).get(o.cls)
            if o.keypoints_3d is not None and names is not None and len(names) == len(o.keypoints_3d):
                p = o.pose
                target = world_to_object(o.keypoints_3d, p.x, p.z, p.theta, p.s)
                V = deform_to_keypoints(V, m.keypoints_of(tuple(names)), target)
                V = object_to_world(V, p.x, p.z, p.theta, p.s)
            else:
                V = object_to_world(V, o.pose.x, o.pose.z, o.pose.theta, o.pose.s)
            mesh = trimesh.Trimesh(V, np.asarray(m.faces), process=False)
        else:
            mesh = _box_mesh(o.box)
        parts.append(mesh)
    if not parts:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int), process=False)
    return trimesh.util.concatenate(parts)


def export_mesh(mockup, path: str | Path, keypoint_names: dict | None = None) -> Path:
    """Write the mockup mesh; ``.obj`` or ``.glb`` by the file's suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".obj", ".glb"):
        raise ValueError(f"mesh file must end in .obj or .glb, got {path.name!r}")
    mesh = mockup_mesh(mockup, keypoint_names)
    if len(mesh.faces) == 0:
        if suffix == ".obj":
            path.write_text("# empty SeeThrough mockup\n")
        else:
            path.write_bytes(_empty_glb())
        return path
    mesh.export(path)
    return path


def _empty_glb() -> bytes:
    """A valid glTF 2.0 binary with one empty scene (trimesh refuses to export nothing)."""
    js = json.dumps({"asset": {"version": "2.0", "generator": "seethrough-pgm"},
                     "scenes": [{"nodes": []}], "scene": 0}).encode()
    js += b" " * (-len(js) % 4)
    return struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(js)) + struct.pack("<I4s", len(js), b"JSON") + js
