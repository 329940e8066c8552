"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SEETHROUGH_SHARED", ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The read-only ``../shared`` folder; tests needing it skip where it is absent."""
    if not SHARED.is_dir():
        pytest.skip("../shared is absent on this machine")
    return SHARED


#: The stand-in detector's camera and chairs (``fake_detector``).
FAKE_CAM_ARGS = dict(height_m=1.8, pitch_deg=25, fov_deg=60, width=160, height=120)
FAKE_POSES = ((-0.35, 3.0, 0.0, 1.0), (0.35, 3.0, 0.0, 1.0))


class FixedDetector:
    """Stand-in detector: the same maps (two chairs seen by ``FAKE_CAM_ARGS``) for any image;
    ``seen`` lists the shapes of the images it was given."""

    sigma = 3.0

    def __init__(self, obj):
        import numpy as np

        from seethrough_pgm.camera import Camera
        from seethrough_pgm.geometry import object_to_world
        from seethrough_pgm.keypoints import Heatmaps, keypoint_maps

        cam = Camera.look(**FAKE_CAM_ARGS)
        kp = np.stack([object_to_world(obj.template.mean_, *p) for p in FAKE_POSES])
        m = (0.9 * keypoint_maps(cam.project(kp), (120, 160), 3.0)).max(0)
        self.hm = Heatmaps(m.astype(np.float32), obj.channels, (160, 120),
                           classes=(obj.name,) * len(obj.channels))
        self.seen = []

    def heatmaps(self, image):
        import numpy as np

        self.seen.append(np.asarray(image).shape)
        return self.hm

    def peaks(self, hm, threshold=0.3, nms_radius=6.0):
        from seethrough_pgm.keypoints import peaks

        return peaks(hm, threshold, nms_radius)


@pytest.fixture
def fake_detector(monkeypatch):
    """The shipped detector replaced by :class:`FixedDetector`, and few candidate starts (the
    two chairs need no more)."""
    from seethrough_pgm.candidates import CandidateConfig
    from seethrough_pgm.keypoints.detector import KeypointDetector
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.pipeline import SeeThrough

    obj = ObjectClass.load("chair", priors=False)
    det = FixedDetector(obj)
    monkeypatch.setattr(KeypointDetector, "load_default", classmethod(lambda cls, **kw: det))
    orig = SeeThrough.__init__

    def small(self, *a, **kw):
        kw.setdefault("candidate_config", CandidateConfig(n_starts=4, init_iters=15, refine_iters=8))
        orig(self, *a, **kw)

    monkeypatch.setattr(SeeThrough, "__init__", small)
    return det
