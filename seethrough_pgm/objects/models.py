"""Procedural object models: triangle meshes with labelled 3D keypoints.

Every model stands on the floor (y = 0) in its own frame, faces -z (its right side is +x) and
is centred on its bounding box in x and z, in metres. A model is reproducible from its id
``"{cls}/{style}/{seed}"`` (:func:`model_from_id`), so scene files need not store meshes.

Chairs come in the styles of :data:`CHAIR_STYLES`; proportions are drawn from the statistics
measured on KeypointNet's chairs (``seethrough_pgm/data/chair_proportions.json``, made by
``seethrough_pgm.synth.calibrate``). Tables (:data:`TABLE_STYLES`) carry 8 keypoints; sofas,
plants and partitions are occluders without keypoints.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from seethrough_pgm.objects.chairs import _CHAIR_BUILDERS, _sample_proportions, chair_proportions
from seethrough_pgm.objects.clutter import CLUTTER_STYLES, build_clutter
from seethrough_pgm.objects.furniture import _partition, _plant, _sofa, _table
from seethrough_pgm.objects.mesh import _BOX_FACES, _P, PART_NAMES, _Mesh  # noqa: F401 (old private names)

__all__ = [
    "CHAIR_KEYPOINTS",
    "CHAIR8",
    "TABLE_KEYPOINTS",
    "KEYPOINTS",
    "CLASSES",
    "STYLES",
    "CHAIR_STYLES",
    "TABLE_STYLES",
    "PART_NAMES",
    "ObjectModel",
    "generate_model",
    "model_from_id",
    "model_database",
    "keypoint_subset",
    "chair_proportions",
]

#: The 10 standard chair keypoints, in the team's fixed order.
CHAIR_KEYPOINTS: tuple[str, ...] = (
    "back_top_left", "back_top_right",
    "seat_rear_left", "seat_rear_right",
    "seat_front_left", "seat_front_right",
    "leg_front_left", "leg_front_right",
    "leg_rear_left", "leg_rear_right",
)
#: The chair class's 8 keypoints: all but the two rear seat corners.
CHAIR8: tuple[str, ...] = tuple(n for n in CHAIR_KEYPOINTS if not n.startswith("seat_rear"))
#: The 8 table keypoints.
TABLE_KEYPOINTS: tuple[str, ...] = (
    "top_front_left", "top_front_right", "top_rear_left", "top_rear_right",
    "leg_front_left", "leg_front_right", "leg_rear_left", "leg_rear_right",
)
#: Keypoints each class's models carry (occluders carry none).
KEYPOINTS: dict[str, tuple[str, ...]] = {
    "chair": CHAIR_KEYPOINTS,
    "table": TABLE_KEYPOINTS,
    "sofa": (),
    "plant": (),
    "partition": (),
    "clutter": (),  # synth-2 distractors (synth.distractors); appended: earlier ids unchanged
}
CLASSES: tuple[str, ...] = tuple(KEYPOINTS)
CHAIR_STYLES: tuple[str, ...] = (
    "four_leg_open",   # wooden four-legged chair, open (slatted) back
    "four_leg_solid",  # four legs, solid back panel
    "armchair",        # with armrests, sometimes upholstered sides
    "stacking",        # thin metal tube legs, flat plastic seat and back
    "shell",           # curved one-piece shell on thin metal legs
    "stool_back",      # bar stool with a low back and a footrest
    "office",          # on a column with a five-spoke base
)
TABLE_STYLES: tuple[str, ...] = ("dining", "desk", "coffee")
STYLES: dict[str, tuple[str, ...]] = {
    "chair": CHAIR_STYLES,
    "table": TABLE_STYLES,
    "sofa": ("two_seat", "three_seat"),
    "plant": ("potted",),
    "partition": ("panel",),
    "clutter": CLUTTER_STYLES,
}


def keypoint_subset(names: tuple[str, ...] | list[str], cls: str = "chair") -> np.ndarray:
    """Indices of ``names`` in the class's full keypoint list (e.g. ``CHAIR8`` -> 8 indices).

    Raises
    ------
    ValueError
        For a name the class does not have.
    """
    full = KEYPOINTS[cls]
    bad = [n for n in names if n not in full]
    if bad:
        raise ValueError(f"unknown {cls} keypoint(s) {bad}; known: {list(full)}")
    return np.array([full.index(n) for n in names], int)


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A generated model (read-only arrays).

    Attributes
    ----------
    cls, style, model_id : str
    vertices : float64 [V, 3]
    faces : int32 [F, 3]
    parts : int8 [F]
        Material slot of each face (index into :data:`PART_NAMES`).
    keypoints : float64 [K, 3]
        In the order of ``keypoint_names``.
    keypoint_names : tuple of str
    dims : tuple (width x, height y, depth z) of the bounding box, metres.
    params : dict
        The sampled proportions (for inspection).
    collision : float64 [B, 6]
        Coarse boxes (lo xyz, hi xyz) in the object frame that scene layouts keep apart.
    """

    cls: str
    style: str
    model_id: str
    vertices: np.ndarray
    faces: np.ndarray
    parts: np.ndarray
    keypoints: np.ndarray
    keypoint_names: tuple[str, ...]
    dims: tuple[float, float, float]
    params: dict
    collision: np.ndarray

    def keypoint(self, name: str) -> np.ndarray:
        """One keypoint by name."""
        return self.keypoints[self.keypoint_names.index(name)]

    def keypoints_of(self, names: tuple[str, ...]) -> np.ndarray:
        """Keypoints ``[len(names), 3]`` in the given order (e.g. :data:`CHAIR8`)."""
        return self.keypoints[keypoint_subset(names, self.cls)]


# ---------------------------------------------------------------- public API
def _chair(rng: np.random.Generator, style: str):
    params = _sample_proportions(rng)
    m, kp = _CHAIR_BUILDERS[style](rng, params, style)
    return m, kp, params


#: Mesh builder of each class: ``(rng, style) -> (mesh, keypoints by name, params)``.
_BUILDERS = {
    "chair": _chair,
    "table": _table,
    "sofa": _sofa,
    "plant": _plant,
    "partition": _partition,
    "clutter": build_clutter,
}


def _build(cls: str, style: str, seed: int) -> ObjectModel:
    rng = np.random.default_rng([seed, CLASSES.index(cls), STYLES[cls].index(style)])
    m, kp, params = _BUILDERS[cls](rng, style)
    V, F, P, prim = m.build()
    # Slanted legs' bottom rings dip a few mm below the floor: cut them at the floor.
    V[:, 1] = np.maximum(V[:, 1], 0.0)
    prim[:, 1] = np.maximum(prim[:, 1], 0.0)
    names = KEYPOINTS[cls]
    K = np.array([kp[n] for n in names], float).reshape(len(names), 3)
    lo, hi = V.min(0), V.max(0)
    shift = np.array([(lo[0] + hi[0]) / 2, 0.0, (lo[2] + hi[2]) / 2])
    V = V - shift
    K = K - shift
    dims = tuple(float(v) for v in (hi - lo))
    coll = _collision_boxes(cls, V, prim - np.tile(shift, 2), K)
    if lo[1] < -1e-9:
        raise AssertionError(f"{cls}/{style}/{seed}: mesh below the floor ({lo[1]})")
    for a in (V, F, P, K, coll):
        a.setflags(write=False)
    return ObjectModel(cls=cls, style=style, model_id=f"{cls}/{style}/{seed}", vertices=V, faces=F,
                       parts=P, keypoints=K, keypoint_names=names, dims=dims,
                       params={k: float(v) for k, v in params.items()}, collision=coll)


def _band_boxes(V: np.ndarray, cuts: list[float]) -> np.ndarray:
    """AABBs of the vertices in horizontal bands, each spanning its whole band in y."""
    edges = [0.0, *cuts, float(V[:, 1].max())]
    out = []
    for y0, y1 in zip(edges[:-1], edges[1:], strict=True):
        sel = (V[:, 1] >= y0 - 1e-9) & (V[:, 1] <= y1 + 1e-9)
        if sel.sum() == 0 or y1 <= y0:
            continue
        lo, hi = V[sel].min(0), V[sel].max(0)
        out.append([lo[0], y0, lo[2], hi[0], y1, hi[2]])
    return np.array(out)


def _collision_boxes(cls: str, V: np.ndarray, prim: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Coarse object-frame boxes ``[B, 6]`` (lo xyz, hi xyz) used to keep objects apart."""
    if cls == "chair":
        # Bands: base (legs, spokes), seat, and above the seat (back, arms). The upper band
        # starts a little above the seat so a chair's seat slides under a table top while its
        # back or arms stop at the table's edge.
        seat_top = float(K[2:6, 1].max()) + 0.03
        return _band_boxes(V, [0.13, seat_top])
    if cls in ("table", "sofa"):
        return prim.copy()
    if cls == "plant":
        return np.array([prim[0], np.concatenate([prim[1:, :3].min(0), prim[1:, 3:].max(0)])])
    return np.concatenate([V.min(0), V.max(0)])[None]


def _check_cls_style(cls: str, style: str | None) -> None:
    if cls not in STYLES:
        raise ValueError(f"unknown object class {cls!r}; known: {list(STYLES)}")
    if style is not None and style not in STYLES[cls]:
        raise ValueError(f"unknown {cls} style {style!r}; known: {list(STYLES[cls])}")


@functools.lru_cache(maxsize=4096)
def _cached(cls: str, style: str, seed: int) -> ObjectModel:
    return _build(cls, style, seed)


def generate_model(cls: str, rng: np.random.Generator | int | None = None,
                   style: str | None = None) -> ObjectModel:
    """Generate one model of class ``cls``.

    Parameters
    ----------
    cls : str
        One of :data:`CLASSES`.
    rng : numpy Generator or int
        Source of the model's seed (a model is then rebuilt from its id alone).
    style : str, optional
        One of ``STYLES[cls]``; drawn uniformly when omitted.

    Examples
    --------
    >>> m = generate_model("chair", 0, style="office")
    >>> m.keypoints.shape, m.model_id == model_from_id(m.model_id).model_id
    ((10, 3), True)
    """
    _check_cls_style(cls, style)
    rng = np.random.default_rng(rng)
    if style is None:
        style = STYLES[cls][int(rng.integers(len(STYLES[cls])))]
    seed = int(rng.integers(2**31 - 1))
    return _cached(cls, style, seed)


def model_from_id(model_id: str) -> ObjectModel:
    """Rebuild a model from ``"{cls}/{style}/{seed}"``.

    Raises
    ------
    ValueError
        For an id that does not parse or names an unknown class or style.
    """
    parts = str(model_id).split("/")
    if len(parts) != 3 or not parts[2].isdigit():
        raise ValueError(f"model id {model_id!r}: expected 'class/style/seed'")
    cls, style, seed = parts
    _check_cls_style(cls, style)
    return _cached(cls, style, int(seed))


def model_database(cls: str, n: int, seed: int = 0,
                   styles: tuple[str, ...] | None = None) -> list[ObjectModel]:
    """``n`` models of a class, styles cycled evenly (deterministic in ``seed``)."""
    styles = tuple(styles or STYLES[cls])
    for s in styles:
        _check_cls_style(cls, s)
    rng = np.random.default_rng(seed)
    return [generate_model(cls, rng, styles[i % len(styles)]) for i in range(n)]
