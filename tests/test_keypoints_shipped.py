"""The shipped keypoint weights: load without the network, beat a floor on fresh renders.

The renders are generated here (test-split seeds, models unseen in training), so nothing
outside the package is needed.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from seethrough_pgm.keypoints import KeypointDetector
from seethrough_pgm.keypoints.detector import DEFAULT_WEIGHTS

# Floors well above chance (uniform random peaks, as many as the detector gives, find about 5%
# of the keypoints within 5% of the width) and below what the shipped weights measure on this
# set (recall visible 0.77, precision 0.62 at the shipped threshold 0.35).
FLOOR_RECALL_VISIBLE = 0.7
FLOOR_PRECISION = 0.5

@pytest.fixture(scope="module")
def detector():
    # The weights ship with the package: their absence is a failure, not a skip.
    assert DEFAULT_WEIGHTS.is_file(), f"shipped keypoint weights missing: {DEFAULT_WEIGHTS}"
    return KeypointDetector.load_default()


def test_shipped_weights_load_and_describe_themselves(detector):
    meta = json.loads(DEFAULT_WEIGHTS.with_suffix(".json").read_text())
    assert "train-keypoints" in meta["command"]
    assert meta["data_seeds"] and "validation" in meta
    assert detector.classes[0] == "chair" and len(detector.channels) >= 8
    assert detector.threshold == pytest.approx(meta["threshold"])
    assert DEFAULT_WEIGHTS.stat().st_size < 8e6


def test_shipped_detector_beats_floor_on_fresh_renders(detector, tmp_path):
    from seethrough_pgm.keypoints.data import load_keypoint_data
    from seethrough_pgm.keypoints.train import evaluate_model
    from seethrough_pgm.synth.dataset import write_dataset

    write_dataset(tmp_path, 8, seed=777, split="test", stratify=False, progress=False)
    data = load_keypoint_data(tmp_path, detector.config, progress=False)
    m = evaluate_model(detector.model, data, (detector.threshold,), detector.nms_radius)
    row = m["by_threshold"][f"{detector.threshold:.2f}"]
    assert row["n_visible"] > 30
    assert row["recall_visible"] >= FLOOR_RECALL_VISIBLE, row
    assert row["precision"] >= FLOOR_PRECISION, row


def test_shipped_detector_on_resized_render(detector):
    from seethrough_pgm.synth.render import sample_image

    res = sample_image(12345)
    img = res.image
    big = np.repeat(np.repeat(img, 2, 0), 2, 1)  # 640x480, same content
    a = detector.peaks(detector.heatmaps(img))
    b = detector.peaks(detector.heatmaps(big))
    # the same peaks, in each image's own pixels (up to resampling noise)
    for pa, pb in zip(a, b, strict=True):
        strong = pa[pa[:, 2] > detector.threshold + 0.15]
        for p in strong:
            if len(pb) == 0:
                pytest.fail(f"peak {p} lost after resizing")
            d = np.hypot(*(pb[:, :2] / 2 - p[:2]).T).min()
            assert d < 3.0, (p, pb)
