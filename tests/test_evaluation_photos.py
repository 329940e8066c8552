"""The real-photo benchmark: box scoring, photo folders, and ``seethrough evaluate`` on one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from seethrough_pgm.cli import main as cli
from seethrough_pgm.evaluation.photos import (
    iou2d,
    is_photo_folder,
    match_boxes,
    mockup_boxes,
    photo_items,
    photo_scores,
    photos_digest,
    read_boxes,
    summarise,
)
from seethrough_pgm.paths import shared_dir
from seethrough_pgm.synth.render import sample_image
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.mockup import MockupObject, SceneMockup
from seethrough_pgm.world.schema import Pose


def test_iou2d_against_hand_values():
    a = np.array([[0, 0, 2, 2], [0, 0, 1, 1]], float)
    b = np.array([[1, 1, 3, 3], [0, 0, 2, 2], [5, 5, 6, 6]], float)
    want = np.array([[1 / 7, 1.0, 0.0], [0.0, 0.25, 0.0]])
    assert np.allclose(iou2d(a, b), want)
    assert iou2d(np.zeros((0, 4)), b).shape == (0, 3)


def test_match_boxes_is_one_to_one_and_greedy():
    truth = np.array([[0, 0, 10, 10], [100, 100, 110, 110]], float)
    pred = np.array([[0, 0, 10, 10], [1, 1, 10, 10], [50, 50, 60, 60]], float)
    # the exact box takes the first chair; its near copy has no chair left
    assert match_boxes(pred, truth, 0.5) == (1, 2, 1)
    assert match_boxes(np.zeros((0, 4)), truth, 0.5) == (0, 0, 2)
    assert match_boxes(pred, np.zeros((0, 4)), 0.5) == (0, 3, 0)
    # IoU exactly at the threshold is not a match (IoU > threshold)
    half = np.array([[0, 0, 10, 5]], float)  # IoU 0.5 with the first chair
    assert match_boxes(half, truth[:1], 0.5) == (0, 1, 1)
    assert match_boxes(half, truth[:1], 0.3) == (1, 0, 0)


def test_summarise_pools_counts_and_phantoms():
    rows = {
        "a": photo_scores(np.array([[0, 0, 10, 10]], float), np.array([[0, 0, 10, 10], [20, 20, 30, 30]], float)),
        "free": photo_scores(np.array([[0, 0, 5, 5], [6, 6, 9, 9]], float), np.zeros((0, 4))),
    }
    s = summarise(rows)
    r = s["iou2d@0.5"]
    assert (r["tp"], r["fp"], r["fn"]) == (1, 2, 1)
    assert r["precision"] == pytest.approx(1 / 3) and r["recall"] == pytest.approx(0.5)
    assert r["f1"] == pytest.approx(0.4)
    assert s["chair_free_photos"] == 1 and s["phantoms_per_chair_free_photo"] == 2.0
    assert summarise({"a": rows["a"]})["phantoms_per_chair_free_photo"] is None


def test_read_boxes_names_the_bad_entry(tmp_path):
    p = tmp_path / "detections.json"
    p.write_text(json.dumps([{"bbox": [0, 0, 5, 5], "class": "chair"},
                             {"bbox": [0, 0, 5, 5], "class": "table"}]))
    assert read_boxes(p).tolist() == [[0, 0, 5, 5]]
    p.write_text(json.dumps([{"bbox": [0, 0, 5, 5], "class": "chair"}, {"bbox": [3, 0, 1, 5], "class": "chair"}]))
    with pytest.raises(ValueError, match=r"\[1\]\.bbox.*\[3, 0, 1, 5\]"):
        read_boxes(p)
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        read_boxes(p)


def _chair_at(x: float, z: float) -> MockupObject:
    return MockupObject(cls="chair", pose=Pose(x, z, 0.0), dims=(0.5, 0.9, 0.5), model_id="m", score=0.9)


def test_mockup_boxes_project_and_clip():
    cam = Camera.look(height_m=1.5, width=320, height=240)
    f = cam.R[2] * np.array([1.0, 0.0, 1.0])  # the camera's viewing direction on the floor
    f /= np.linalg.norm(f)
    right = np.array([-f[2], 0.0, f[0]])
    c = np.asarray(cam.center, float)
    at = lambda p: _chair_at(float(p[0]), float(p[2]))  # noqa: E731
    ahead, behind = c + 3 * f, c - 3 * f
    sign = 1.0 if cam.project((ahead + 0.5 * right)[None])[0, 0] > 160 else -1.0
    # the first offset whose foot point projects onto the right edge: a chair cut by it
    offs = np.linspace(0, 6, 601)
    u = cam.project(ahead + sign * offs[:, None] * right)[:, 0]
    side = ahead + sign * offs[np.argmax(u >= 320)] * right
    m = SceneMockup(objects=(at(ahead), at(side), at(behind)), camera=cam)
    b = mockup_boxes(m, cam)
    assert b.shape == (2, 4)  # the chair behind the camera has no box
    assert (b[:, [0, 2]] >= 0).all() and (b[:, [0, 2]] <= 320).all()
    assert (b[:, [1, 3]] >= 0).all() and (b[:, [1, 3]] <= 240).all()
    assert b[0, 0] < 160 < b[0, 2]  # the chair ahead straddles the image centre
    assert b[1, 2] == 320  # the side chair is cut by the right edge


def _photo_folder(root: Path, seeds=(3, 4)) -> Path:
    """Renders written as photos: img.jpg, chair boxes from the instance masks, intrinsics
    for the first one only (the second one's camera is estimated)."""
    for k, seed in enumerate(seeds):
        r = sample_image(seed)
        d = root / f"photo{k}"
        d.mkdir(parents=True)
        Image.fromarray(r.image).save(d / "img.jpg", quality=95)
        dets = []
        for i, o in enumerate(r.annotation.scene.objects):
            ys, xs = np.nonzero(r.instance == i + 1)
            if len(xs) > 20:
                dets.append({"bbox": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                             "class": o.cls})
        (d / "detections.json").write_text(json.dumps(dets))
        if k == 0:
            np.savetxt(d / "cam_K.txt", r.annotation.camera.K)
    return root


def test_photo_folder_recognised_and_hashed(tmp_path):
    root = _photo_folder(tmp_path / "photos")
    (root / "notes").mkdir()  # a subfolder without the two files is no photo
    assert is_photo_folder(root)
    items = photo_items(root)
    assert [it.stem for it in items] == ["photo0", "photo1"]
    assert items[0].intrinsics is not None and items[1].intrinsics is None
    d0 = photos_digest(items)
    (root / "photo1" / "detections.json").write_text("[]")
    assert photos_digest(photo_items(root)) != d0
    assert not is_photo_folder(tmp_path / "absent")
    with pytest.raises(FileNotFoundError, match="no photo folders"):
        photo_items(root / "notes")


def _tree(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in sorted(root.rglob("*"))}


def test_evaluate_scores_a_photo_folder_in_place(tmp_path, capsys):
    root = _photo_folder(tmp_path / "photos")
    before = _tree(root)
    out = tmp_path / "report"
    rc = cli(["evaluate", "--data", str(root), "--methods", "detector", "--out", str(out), "--quiet"])
    assert rc == 0
    assert _tree(root) == before  # read in place: nothing written there
    m = json.loads((out / "metrics.json").read_text())
    assert m["kind"] == "photos" and m["photos"] == ["photo0", "photo1"]
    r = m["methods"]["detector"]
    for t in ("0.5", "0.3"):
        assert set(r[f"iou2d@{t}"]) >= {"precision", "recall", "f1"}
    assert r["boxed"] == sum(len(read_boxes(root / s / "detections.json")) for s in m["photos"])
    assert r["iou2d@0.3"]["tp"] >= r["iou2d@0.5"]["tp"]
    assert (out / "gallery.png").is_file() and (out / "table.md").is_file()
    assert sorted(p.name for p in (out / "gallery" / "detector").iterdir()) == ["photo0.png", "photo1.png"]
    cached = _tree(out / "cache")
    assert cli(["evaluate", "--data", str(root), "--methods", "detector", "--out", str(out), "--quiet"]) == 0
    assert _tree(out / "cache") == cached  # the rerun reused every photo
    assert json.loads((out / "metrics.json").read_text())["methods"] == m["methods"]


def test_evaluate_refuses_what_photos_cannot_do(tmp_path, capsys):
    root = _photo_folder(tmp_path / "photos", seeds=(3,))
    rc = cli(["evaluate", "--data", str(root), "--methods", "detector", "--out", str(tmp_path / "r"),
              "--detector", "simulated"])
    assert rc == 2 and "no annotations" in capsys.readouterr().err


def test_evaluate_on_an_absent_folder_is_one_line(tmp_path, capsys):
    rc = cli(["evaluate", "--data", str(tmp_path / "nowhere"), "--methods", "detector",
              "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "nowhere" in err


@pytest.mark.skipif(shared_dir() is None, reason="../shared is absent (the real development photos)")
def test_the_development_photos_are_a_photo_folder():
    root = shared_dir() / "data" / "real"
    items = photo_items(root)
    assert is_photo_folder(root) and len(items) == 18
    assert sum(len(it.boxes()) for it in items) == 54
