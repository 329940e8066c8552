"""Tests for seethrough_pgm.objects.models (old path seethrough_pgm.synth.models) and the KeypointNet calibration."""

from __future__ import annotations

import numpy as np
import pytest

from seethrough_pgm.objects import models
from seethrough_pgm.objects.models import (
    CHAIR8,
    CHAIR_KEYPOINTS,
    STYLES,
    TABLE_KEYPOINTS,
    generate_model,
    keypoint_subset,
    model_database,
    model_from_id,
)


def test_all_exports():
    for name in models.__all__:
        assert hasattr(models, name)


def test_keypoint_sets():
    assert len(CHAIR_KEYPOINTS) == 10 and len(CHAIR8) == 8 and len(TABLE_KEYPOINTS) == 8
    assert "seat_rear_left" not in CHAIR8
    assert keypoint_subset(CHAIR8).tolist() == [0, 1, 4, 5, 6, 7, 8, 9]
    with pytest.raises(ValueError, match="armrest"):
        keypoint_subset(["armrest"])


@pytest.mark.parametrize("cls", list(STYLES))
def test_every_style_builds_sane_models(cls):
    for style in STYLES[cls]:
        for seed in range(6):
            m = generate_model(cls, seed, style)
            assert m.style == style and m.cls == cls
            assert m.faces.max() < len(m.vertices) and m.faces.min() >= 0
            lo, hi = m.vertices.min(0), m.vertices.max(0)
            assert lo[1] == pytest.approx(0.0, abs=1e-9)  # stands on the floor
            assert np.allclose((lo + hi)[[0, 2]], 0, atol=1e-9)  # centred in x/z
            assert np.allclose(hi - lo, m.dims)
            assert m.keypoints.shape == (len(models.KEYPOINTS[cls]), 3)
            # Keypoints lie within (a hair of) the model's box.
            assert np.all(m.keypoints >= lo - 1e-6) and np.all(m.keypoints <= hi + 1e-6)


@pytest.mark.parametrize("style", models.CHAIR_STYLES)
def test_chair_keypoint_geometry(style):
    for seed in range(8):
        m = generate_model("chair", seed, style)
        k = {n: m.keypoint(n) for n in CHAIR_KEYPOINTS}
        # Own right side is +x, front faces -z, legs on the floor, seat above legs, back above seat.
        for part in ("back_top", "seat_rear", "seat_front", "leg_front", "leg_rear"):
            assert k[f"{part}_right"][0] > k[f"{part}_left"][0]
        assert k["seat_front_left"][2] < k["seat_rear_left"][2]
        assert k["leg_front_left"][2] < k["leg_rear_left"][2]
        for n in ("leg_front_left", "leg_front_right", "leg_rear_left", "leg_rear_right"):
            assert k[n][1] == pytest.approx(0.0, abs=1e-9)
        assert 0.35 < k["seat_front_left"][1] < 0.85
        assert k["back_top_left"][1] > k["seat_rear_left"][1] + 0.1


def test_office_chair_leg_bottoms_are_distinct_spoke_ends():
    for seed in range(10):
        m = generate_model("chair", seed, "office")
        legs = m.keypoints_of(("leg_front_left", "leg_front_right", "leg_rear_left", "leg_rear_right"))
        d = np.linalg.norm(legs[:, None, [0, 2]] - legs[None, :, [0, 2]], axis=-1)
        assert np.all(d[~np.eye(4, dtype=bool)] > 0.1)
        # Front spokes ahead of rear ones, left ones left of right ones.
        assert legs[0, 2] < legs[2, 2] and legs[1, 2] < legs[3, 2]
        assert legs[0, 0] < legs[1, 0] and legs[2, 0] < legs[3, 0]


def test_model_id_roundtrip_and_determinism():
    a = generate_model("chair", np.random.default_rng(5))
    b = model_from_id(a.model_id)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.keypoints, b.keypoints)
    db1 = model_database("chair", 14, seed=3)
    db2 = model_database("chair", 14, seed=3)
    assert [m.model_id for m in db1] == [m.model_id for m in db2]
    assert {m.style for m in db1} == set(models.CHAIR_STYLES)
    with pytest.raises(ValueError, match="style"):
        model_from_id("chair/throne/3")
    with pytest.raises(ValueError, match="class/style/seed"):
        model_from_id("chair-3")


def test_calibrated_proportions_file():
    cal = models.chair_proportions()
    assert cal["params"] and len(cal["mean"]) == len(cal["params"])
    i = cal["params"].index("seat_width_front")
    assert 0.35 < cal["mean"][i] < 0.6


def test_calibration_on_keypointnet(shared_dir):
    from seethrough_pgm.synth.calibrate import calibrate

    res = calibrate(shared_dir / "data/keypointnet/chair.json")
    shipped = models.chair_proportions()
    assert res["n_chairs"] == shipped["n_chairs"]
    assert np.allclose(res["mean"], shipped["mean"], atol=1e-3)
    assert 0.7 < res["heights"]["back_top_mean"] < 1.1
