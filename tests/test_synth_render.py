"""Tests for seethrough_pgm.synth.render: rasteriser, ground truth, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from seethrough_pgm.camera import Camera
from seethrough_pgm.schema import Pose, Room, Scene, SceneObject
from seethrough_pgm.synth import render
from seethrough_pgm.synth.models import generate_model
from seethrough_pgm.synth.render import (
    DEPTH_TOL,
    DEPTH_TOL_REL,
    KEYPOINT_RADIUS,
    rasterize,
    render_scene,
    sample_image,
)

SIZE = (160, 120)


@pytest.fixture(scope="module")
def images():
    return [sample_image(s, size=SIZE) for s in range(6)]


def test_all_exports():
    for name in render.__all__:
        assert hasattr(render, name)


def test_rasterize_matches_brute_force():
    rng = np.random.default_rng(0)
    W, H = 40, 30
    uv = rng.uniform([-5, -5], [45, 35], size=(6, 3, 2))
    z = rng.uniform(1, 5, size=(6, 3))
    zbuf, tri, _, _ = rasterize(uv, z, W, H)
    jj, ii = np.meshgrid(np.arange(W), np.arange(H))
    P = np.stack([jj, ii], -1).reshape(-1, 2).astype(float)
    best = np.full(len(P), np.inf)
    for t in range(6):
        a, b, c = uv[t]
        T = np.array([b - a, c - a]).T
        lam = np.linalg.solve(T, (P - a).T).T  # barycentric (l1, l2)
        bary = np.c_[1 - lam.sum(1), lam]
        inside = np.all(bary >= 1e-4, 1)
        dep = 1 / (bary / z[t]).sum(1)
        best = np.where(inside & (dep < best), dep, best)
    got = zbuf.ravel()
    sure = np.isfinite(best)
    assert np.allclose(got[sure], best[sure], rtol=1e-4)
    # Pixels outside every triangle stay empty (edge pixels within tolerance may differ).
    assert np.isinf(got[~sure]).mean() > 0.97


def _one_chair_scene(theta=0.3, z=3.0):
    m = generate_model("chair", 1, "four_leg_solid")
    o = SceneObject("chair", Pose(0.0, z, theta), m.dims, m.model_id, m.style)
    return Scene((o,), Room(-3, 3, -1, 6, 2.8)), m


def test_depth_and_room_geometry():
    scene, _ = _one_chair_scene()
    cam = Camera.look(pitch_deg=20, width=160, height=120)
    res = render_scene(scene, cam, rng=0, randomize=False)
    floor = res.surface == 1
    assert floor.any() and (res.surface == 2).any() and (res.surface == 4).any()
    # Floor depth agrees with the camera's ground intersection.
    ii, jj = np.nonzero(floor)
    X = cam.ground_points(np.c_[jj, ii].astype(float))
    assert np.allclose(cam.depth(X), res.depth[ii, jj], rtol=1e-4)
    # The object's pixels are its instance, nearer than the room behind them.
    assert set(np.unique(res.instance)) == {0, 1}
    assert np.all(res.depth[res.instance == 1] < 6.5)


def test_visible_keypoints_lie_on_their_object(images):
    centre_hits = total = 0
    for res in images:
        for a in res.annotation.objects:
            z = res.camera.depth(a.keypoints_3d)
            for k, f in enumerate(a.visibility):
                if f != "visible":
                    continue
                u, v = np.round(a.keypoints_2d[k]).astype(int)
                r = KEYPOINT_RADIUS
                win = res.instance[max(v - r, 0):v + r + 1, max(u - r, 0):u + r + 1]
                dep = res.depth[max(v - r, 0):v + r + 1, max(u - r, 0):u + r + 1]
                ok = (win == a.index + 1) & (np.abs(dep - z[k]) < DEPTH_TOL + DEPTH_TOL_REL * z[k])
                assert ok.any()
                centre_hits += res.instance[v, u] == a.index + 1
                total += 1
    assert total > 50
    assert centre_hits / total > 0.55


def test_occluded_keypoints_have_something_in_front(images):
    n = bad = 0
    for res in images:
        for a in res.annotation.objects:
            z = res.camera.depth(a.keypoints_3d)
            for k, f in enumerate(a.visibility):
                if f != "occluded":
                    continue
                u, v = np.round(a.keypoints_2d[k]).astype(int)
                dep = res.depth[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]
                n += 1
                bad += not (dep < z[k] - DEPTH_TOL - DEPTH_TOL_REL * z[k]).any()
    assert n > 10 and bad <= max(1, 0.03 * n)


def test_visibility_is_monotonic_against_alone_render(images):
    res = images[0]
    sc = res.scene
    for a in res.annotation.objects[:4]:
        alone = render_scene(Scene((sc.objects[a.index],), sc.room), res.camera, rng=0,
                             randomize=False)
        flags = alone.annotation.objects[0].visibility
        for full, solo in zip(a.visibility, flags, strict=True):
            if full == "visible":
                assert solo == "visible"
            if full == "outside":
                assert solo == "outside"
        assert alone.annotation.objects[0].pixels >= a.pixels
        assert alone.annotation.objects[0].pixels == a.extras["pixels_alone"]


def test_boxes_and_fractions(images):
    for res in images:
        for a in res.annotation.objects:
            assert a.extras["in_view"]  # out-of-view objects were dropped
            assert np.allclose(a.extras["box_3d"], res.scene.objects[a.index].box3d(), atol=1e-4)
            assert 0.0 <= a.visible_fraction <= 1.0 + 1e-9
            if a.box_visible is not None:
                x0, y0, x1, y1 = a.box_visible
                ax0, ay0, ax1, ay1 = a.box_amodal
                assert x0 >= ax0 - 1.0 and y0 >= ay0 - 1.0 and x1 <= ax1 + 1.0 and y1 <= ay1 + 1.0
                assert a.pixels == (res.instance == a.index + 1).sum()


def test_same_seed_same_bytes():
    a = sample_image(7, size=SIZE)
    b = sample_image(7, size=SIZE)
    assert a.image.tobytes() == b.image.tobytes()
    assert a.depth.tobytes() == b.depth.tobytes()
    assert a.annotation.to_dict() == b.annotation.to_dict()
    c = sample_image(8, size=SIZE)
    assert a.image.tobytes() != c.image.tobytes()


def test_size_argument_resizes_camera():
    scene, _ = _one_chair_scene()
    cam = Camera.look(pitch_deg=20)
    res = render_scene(scene, cam, size=(80, 60), randomize=False)
    assert res.image.shape == (60, 80, 3) and res.camera.width == 80


# ---------------------------------------------------------------- caps
def _chairs(n, scale=1.0, z=4.0):
    from seethrough_pgm.synth.render import sample_image

    o = next(o for o in sample_image(0).annotation.scene.objects if o.cls == "chair")
    return Scene(tuple(SceneObject(o.cls, Pose(0.3 * (i % 7) - 1.0, z + 0.3 * (i // 7), 0.1 * i, scale),
                                   o.dims, o.model_id, o.style) for i in range(n)))


def test_render_caps_refuse_before_rasterising(monkeypatch):
    from seethrough_pgm.schema import MAX_SCENE_OBJECTS

    cam = Camera.look(width=160, height=120)
    with pytest.raises(ValueError, match=f"at most {MAX_SCENE_OBJECTS}"):
        render.render_scene(_chairs(MAX_SCENE_OBJECTS + 1), cam)
    with pytest.raises(ValueError, match="Mpx"):
        render.render_scene(_chairs(1), cam, size=(4000, 3000))
    monkeypatch.setattr(render, "MAX_FRAGMENTS", 2_000)
    with pytest.raises(ValueError, match="at most 2,000"):
        render.render_scene(_chairs(3, scale=5.0, z=1.0), cam)


def test_scene_at_the_object_cap_renders_in_reasonable_time():
    import time

    from seethrough_pgm.schema import MAX_SCENE_OBJECTS

    t = time.perf_counter()
    res = render.render_scene(_chairs(MAX_SCENE_OBJECTS), Camera.look(width=160, height=120))
    assert len(res.annotation.objects) == MAX_SCENE_OBJECTS
    assert time.perf_counter() - t < 30  # measured 2.5 s at 320x240 on one core


def test_pixels_alone_match_a_per_object_mask():
    """The annotation's pixels_alone (distinct covered pixels per object) without an N x HW mask."""
    scene = _chairs(12, z=2.5)
    cam = Camera.look(width=96, height=72)
    res = render.render_scene(scene, cam, randomize=False)
    alone = []
    for o in scene.objects:
        r = render.render_scene(Scene((o,)), cam, randomize=False)
        alone.append(int((r.instance > 0).sum()))
    assert [a.extras["pixels_alone"] for a in res.annotation.objects] == alone
