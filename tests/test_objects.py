"""Tests of object classes: chair and table through the same code paths."""

from __future__ import annotations

import numpy as np
import pytest

from seethrough_pgm import objects as O
from seethrough_pgm.candidates import generate_candidates
from seethrough_pgm.objects import (
    CHAIR_KEYPOINTS,
    TABLE_KEYPOINTS,
    ObjectClass,
    chair_class,
    table_class,
)
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.geometry import object_to_world


def test_all():
    for name in O.__all__:
        assert hasattr(O, name)


def test_shipped_classes_load():
    chair, table = chair_class(priors=False), table_class(priors=False)
    assert chair.keypoint_names == CHAIR_KEYPOINTS and len(CHAIR_KEYPOINTS) == 8
    assert "seat_rear_left" not in CHAIR_KEYPOINTS
    assert table.keypoint_names == TABLE_KEYPOINTS
    for c in (chair, table):
        assert c.template.n_keypoints == 8 and c.n_shape >= 1
        assert len(c.models) == len(c.model_ids) > 50
        # leg bottoms stand on the floor; derived, not declared
        assert set(c.floor_keypoints.tolist()) == {c.index(n) for n in c.keypoint_names if n.startswith("leg_")}
        assert np.all(c.models[:, c.index("leg_front_left"), 2] < c.models[:, c.index("leg_rear_left"), 2])
        assert np.all(c.models[:, c.index("leg_front_left"), 0] < c.models[:, c.index("leg_front_right"), 0])


def test_nearest_model():
    chair = chair_class(priors=False)
    idx, ids = chair.nearest_model(chair.template.database_p_[[3, 9]])
    assert idx.tolist() == [3, 9] and ids == (chair.model_ids[3], chair.model_ids[9])


def test_symmetry_and_flip():
    chair = chair_class(priors=False)
    assert len(chair.symmetry) == 4
    perm = chair.flip_permutation
    names = [chair.keypoint_names[i] for i in perm]
    assert names[0] == "back_top_right" and names[1] == "back_top_left"
    assert np.array_equal(perm[perm], np.arange(8))
    # mirrored models (x -> -x, left <-> right) stay in the database's distribution
    mir = chair.models[:, perm] * [-1, 1, 1]
    err = chair.template.reconstruction_error(mir).mean()
    assert err < 2 * chair.template.reconstruction_error(chair.models).mean() + 0.01


def test_procedural_same_path_for_both_classes():
    c = chair_class("procedural", n=40, seed=3)
    t = table_class("procedural", n=30, seed=3)
    assert type(c) is type(t) is ObjectClass
    assert c.model_ids[0].startswith("chair/") and t.model_ids[0].startswith("table/")
    # fewest components above each class's shipped variance (chair 0.97, table 0.85)
    for obj, v in ((c, 0.97), (t, 0.85)):
        r = obj.template.explained_variance_ratio_
        assert r.sum() > v and r[:-1].sum() <= v
    lean = chair_class("procedural", n=40, seed=3, variance=0.85)
    assert lean.n_shape < c.n_shape and lean.template.explained_variance_ratio_.sum() > 0.85
    # the shipped chair template is the procedural fit at its stated variance
    shipped = chair_class(priors=False)
    assert shipped.n_shape == chair_class("procedural", n=400, seed=0).n_shape


def test_table_candidates_through_the_same_code():
    table = table_class(priors=False)
    cam = Camera.look(pitch_deg=25)
    g = (0.2, 3.5, 0.4)
    uv = cam.project(object_to_world(table.template.mean_, *g))
    c = generate_candidates(table, cam, [uv[k : k + 1] for k in range(8)])
    assert len(c) >= 1 and set(c.cls.tolist()) == {"table"}
    # a table is (near) 180-degree symmetric: accept either azimuth
    d = np.hypot(c.x - g[0], c.z - g[1])
    assert d.min() < 0.1


def test_from_models_and_priors():
    rng = np.random.default_rng(0)
    base = np.array([[-0.2, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.5, 0.1]])
    models = base + 0.02 * rng.normal(size=(30, 3, 3))
    c = ObjectClass.from_models("stool", ["foot_left", "foot_right", "top"], models)
    assert c.symmetry == ((0, 1),) and c.channels == c.keypoint_names
    from seethrough_pgm.objects.prior import PairPrior

    X = np.c_[rng.normal(0.6, 0.05, (50, 1)), rng.normal(0, 0.05, (50, 2))]
    c2 = c.with_prior("stool", PairPrior(1).fit(X))
    assert c2.prior("stool").n_samples_ == 50 and not c.pair_priors
    with pytest.raises(KeyError, match="no pair prior"):
        c.prior("table")
    with pytest.raises(TypeError):
        c2.pair_priors["x"] = None


def test_bad_input():
    m = np.zeros((10, 3, 3)) + np.arange(3)[None, :, None]
    m = m + np.random.default_rng(0).normal(size=m.shape) * 0.01
    with pytest.raises(ValueError, match="distinct"):
        ObjectClass.from_models("x", ["a", "a", "b"], m)
    with pytest.raises(ValueError, match="2 keypoint names for 3"):
        ObjectClass.from_models("x", ["a", "b"], m)
    with pytest.raises(FileNotFoundError, match="fit-template"):
        ObjectClass.load("no_such_class")
    with pytest.raises(ValueError, match="unknown template source"):
        chair_class("bogus")


def test_azimuth_symmetry_is_a_field():
    import dataclasses

    assert (O.AZIMUTH_SYMMETRY["chair"], O.AZIMUTH_SYMMETRY["table"]) == (1, 2)
    assert chair_class(priors=False).azimuth_symmetry == 1
    assert table_class(priors=False).azimuth_symmetry == 2
    assert ObjectClass.load("table", priors=False).azimuth_symmetry == 2
    rng = np.random.default_rng(0)
    models = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]) + 0.05 * rng.normal(size=(10, 3, 3))
    names = ["a_left", "a_right", "top"]
    assert ObjectClass.from_models("thing", names, models).azimuth_symmetry == 1  # not shipped: none
    assert ObjectClass.from_models("table", names, models).azimuth_symmetry == 2  # the shipped default
    square = ObjectClass.from_models("stool", names, models, azimuth_symmetry=4)
    assert square.azimuth_symmetry == 4 and square.refit_template(0.9).azimuth_symmetry == 4
    assert dataclasses.replace(square, name="chair").azimuth_symmetry == 4  # data, not the name
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(ValueError, match="azimuth_symmetry"):
            ObjectClass.from_models("thing", names, models, azimuth_symmetry=bad)


@pytest.mark.parametrize("old, new", [
    ("seethrough_pgm.template", "seethrough_pgm.objects.template"),
    ("seethrough_pgm.prior", "seethrough_pgm.objects.prior"),
    ("seethrough_pgm.synth.models", "seethrough_pgm.objects.models"),
])
def test_old_object_paths_are_the_new_modules(old, new):
    import importlib

    mod = importlib.import_module(old)
    assert mod is importlib.import_module(new)
    assert all(hasattr(mod, n) for n in mod.__all__)
