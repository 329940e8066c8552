"""Clutter for the ``synth-2`` generator: furniture that is not a chair, placed in the room.

The keypoint network of ``synth-1`` fires on what real rooms are full of and its renders are
not: cabinets, shelving, beds, lamps, boxes and bags (the straight edges and legs of a chair
without being one). :mod:`seethrough_pgm.objects.clutter` makes them as meshes of the class ``"clutter"`` (no
keypoints; registered in :mod:`seethrough_pgm.objects.models`, so
``model_from_id("clutter/cabinet/7")`` rebuilds one and ``seethrough render`` re-renders a
synth-2 annotation; its names are importable from here too); this module places them:

- against the walls, facing into the room: ``cabinet`` (low, doors and handles), ``wardrobe``
  (tall), ``shelf`` (open bookshelf: sides, boards, coloured books), ``counter`` (sideboard on
  legs), ``bed`` (frame, mattress, headboard, pillow), ``radiator``;
- free on the floor: ``box`` (cardboard, plausible proportions, sometimes stacked two high),
  ``bag`` (a rounded bag with a handle), ``lamp`` (a floor lamp: base, pole, shade), ``bin``,
  ``stool`` (backless, low or bar height: seat and legs like a chair's, no back; a negative);

never overlapping another object's collision boxes, inside the room, and not within 0.3 m of
the camera plane (as :func:`~seethrough_pgm.synth.render.sample_view` keeps the scene's own).
"""

from __future__ import annotations

import math

import numpy as np

from seethrough_pgm.objects.clutter import CLUTTER_STYLES, FLOOR_STYLES, WALL_STYLES, build_clutter
from seethrough_pgm.objects.models import generate_model, model_from_id
from seethrough_pgm.synth.scenes import _pair_overlap, world_boxes
from seethrough_pgm.world.schema import Pose, Scene, SceneObject

__all__ = ["CLUTTER_STYLES", "WALL_STYLES", "FLOOR_STYLES", "build_clutter", "add_clutter"]

# ------------------------------------------------------------------ placement
def _footprint_ok(model, pose, placed_boxes, room, margin=0.005):
    wb = world_boxes(model, pose)
    # inside the room (collision box corners, rotated)
    for cx, cz, hx, hz, th, _, _ in wb:
        c, s = math.cos(th), math.sin(th)
        ex = abs(c) * hx + abs(s) * hz
        ez = abs(s) * hx + abs(c) * hz
        if (cx - ex < room.x_min + margin or cx + ex > room.x_max - margin
                or cz - ez < room.z_min + margin or cz + ez > room.z_max - margin):
            return False, wb
    if len(placed_boxes) and _pair_overlap(wb, np.concatenate(placed_boxes), 0.05).any():
        return False, wb
    return True, wb


def add_clutter(scene: Scene, camera, rng: np.random.Generator, n: int | None = None,
                seed_base: int = 0) -> Scene:
    """The scene with 0-``n`` clutter objects added (drawn from ``rng``; the room is kept).

    Wall pieces stand against a random wall facing into the room, floor pieces anywhere free.
    Objects whose box comes within 0.3 m of the camera plane, or leaves the room, or touches
    another object's collision boxes, are not placed (a few tries each).
    """
    room = scene.room
    if room is None:
        raise ValueError("add_clutter needs a scene with a room (after fit_room)")
    n = int(rng.integers(2, 9)) if n is None else int(n)
    placed = [world_boxes(model_from_id(o.model_id), o.pose) for o in scene.objects]
    objs = list(scene.objects)
    for _ in range(n):
        wall = rng.random() < 0.55
        style = str(rng.choice(WALL_STYLES if wall else FLOOR_STYLES))
        model = generate_model("clutter", int(rng.integers(1 << 30)) + seed_base, style)
        w, _, d = model.dims
        for _try in range(6):
            if wall:
                side = int(rng.integers(4))
                gap = 0.02
                if w > (room.z_max - room.z_min if side < 2 else room.x_max - room.x_min):
                    continue  # wider than the wall: no position to draw (keeps the draws of every other case)
                if side == 0:  # x_min wall, facing +x
                    theta, x, z = -math.pi / 2, room.x_min + d / 2 + gap, rng.uniform(room.z_min + w / 2, room.z_max - w / 2)
                elif side == 1:  # x_max wall, facing -x
                    theta, x, z = math.pi / 2, room.x_max - d / 2 - gap, rng.uniform(room.z_min + w / 2, room.z_max - w / 2)
                elif side == 2:  # z_min wall, facing +z
                    theta, x, z = math.pi, rng.uniform(room.x_min + w / 2, room.x_max - w / 2), room.z_min + d / 2 + gap
                else:  # z_max wall, facing -z
                    theta, x, z = 0.0, rng.uniform(room.x_min + w / 2, room.x_max - w / 2), room.z_max - d / 2 - gap
                if w > (room.z_max - room.z_min if side < 2 else room.x_max - room.x_min) - 0.1:
                    continue
            else:
                if min(room.x_max - room.x_min, room.z_max - room.z_min) < 0.6:
                    continue  # no floor spot 0.3 m from every wall
                theta = rng.uniform(-math.pi, math.pi)
                x = rng.uniform(room.x_min + 0.3, room.x_max - 0.3)
                z = rng.uniform(room.z_min + 0.3, room.z_max - 0.3)
            pose = Pose(float(x), float(z), float(theta), 1.0)
            ok, wb = _footprint_ok(model, pose, placed, room)
            if not ok:
                continue
            o = SceneObject("clutter", pose, model.dims, model.model_id, style)
            zc = camera.depth(o.box3d())
            if zc.max() > 0 and zc.min() < 0.3:
                continue
            objs.append(o)
            placed.append(wb)
            break
    return Scene(tuple(objs), room, scene.layout, scene.seed)
