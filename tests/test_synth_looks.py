"""Generator synth-2 (``synth.looks``, ``synth.distractors``); synth-1 kept byte for byte."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from seethrough_pgm.synth.dataset import image_seed, write_dataset
from seethrough_pgm.synth.distractors import CLUTTER_STYLES, add_clutter
from seethrough_pgm.synth.looks import GENERATORS, sample_image_v2, sampler, texture_sources
from seethrough_pgm.synth.models import STYLES, generate_model, model_from_id
from seethrough_pgm.synth.render import sample_image, sample_view
from seethrough_pgm.synth.scenes import FAMILIES, ModelPool


def _digest(res) -> str:
    h = hashlib.sha256()
    for a in (res.image, res.depth, res.instance):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(json.dumps(res.annotation.to_dict(), sort_keys=True).encode())
    return h.hexdigest()[:16]


def test_synth1_keeps_its_bytes():
    """The first candidates of the benchmark split (``seethrough synth --n 300 --seed 0 --split
    test``) and a train image: digests taken before synth-2 existed."""
    pool = ModelPool(seed=3)  # the test split's pool (4 * seed + 3)
    got = [_digest(sample_image(image_seed(0, "test", i), families=FAMILIES, pool=pool))
           for i in range(2)]
    assert got == ["54bd5d4bb97c5dda", "3efaba234680cf92"]
    img = sample_image(image_seed(0, "train", 5)).image
    assert hashlib.sha256(img.tobytes()).hexdigest()[:16] == "ed1d4424ef74c150"


def test_synth2_keeps_its_bytes():
    """synth-2 is a generator version: once data are made with it, its output must not move.
    A change to synth.looks or synth.distractors that fails this needs a new version
    (synth-3 in looks.GENERATORS), not new digests here. (Textures come from scikit-image's
    sample images: digests taken with scikit-image 0.26.0, numpy 2.4.6.)"""
    pool = ModelPool(seed=1)  # the train split's pool
    got = [_digest(sample_image_v2(image_seed(0, "train", i), pool=pool)) for i in range(2)]
    assert got == ["c76c9e6723252349", "d73801f9b1495ffd"]


def test_synth2_is_deterministic_and_differs_from_synth1():
    s = image_seed(0, "train", 3)
    a, b = sample_image_v2(s), sample_image_v2(s)
    assert _digest(a) == _digest(b)
    assert a.image.shape == (240, 320, 3) and a.image.dtype == np.uint8
    assert not np.array_equal(a.image, sample_image(s).image)
    e = a.annotation.extras
    assert e["generator"] == "synth-2" and e["render_seed"] == s and isinstance(e["chair_free"], bool)


def test_synth2_ground_truth_stays_exact():
    """Clutter, crops and restyling keep the annotation true: visible chair keypoints lie on
    their own object in the instance mask, chair-free rooms have no chair, clutter has no
    keypoints; some images are cropped (zoom > 1)."""
    seen_free, seen_zoom, seen_clutter = False, False, False
    for i in range(40):
        res = sample_image_v2(image_seed(7, "train", i), size=(160, 120))
        e = res.annotation.extras
        classes = [o.cls for o in res.scene.objects]
        if e["chair_free"]:
            seen_free = True
            assert "chair" not in classes
        seen_zoom |= e["zoom"] > 1.0
        seen_clutter |= "clutter" in classes
        for a in res.annotation.objects:
            cls = classes[a.index]
            if cls == "clutter":
                assert len(a.keypoint_names) == 0
            for p, f in zip(a.keypoints_2d, a.visibility, strict=True):
                if f == "visible":
                    x, y = int(round(p[0])), int(round(p[1]))
                    win = res.instance[max(0, y - 1):y + 2, max(0, x - 1):x + 2]
                    assert (win == a.index + 1).any()
        if seen_free and seen_zoom and seen_clutter and i >= 8:
            break
    assert seen_free and seen_zoom and seen_clutter


def test_clutter_models_and_placement():
    assert set(STYLES["clutter"]) == set(CLUTTER_STYLES)
    m = generate_model("clutter", 3, "shelf")
    assert model_from_id(m.model_id).model_id == m.model_id and m.keypoints.shape == (0, 3)
    rng = np.random.default_rng(0)
    scene, cam = sample_view(rng, (160, 120))
    out = add_clutter(scene, cam, rng, n=8)
    new = out.objects[len(scene.objects):]
    assert out.objects[:len(scene.objects)] == scene.objects and len(new) >= 1
    room = out.room
    for o in new:
        fp = o.footprint()
        assert (fp[:, 0] >= room.x_min - 1e-6).all() and (fp[:, 0] <= room.x_max + 1e-6).all()
        assert (fp[:, 1] >= room.z_min - 1e-6).all() and (fp[:, 1] <= room.z_max + 1e-6).all()
        assert cam.depth(o.box3d()).min() >= 0.3 or cam.depth(o.box3d()).max() <= 0


def test_clutter_in_a_room_narrower_than_the_object():
    # a wall object wider than its wall used to make rng.uniform raise (high < low)
    import dataclasses

    rng = np.random.default_rng(1)
    scene, cam = sample_view(rng, (160, 120))
    r = scene.room
    narrow = dataclasses.replace(r, x_max=r.x_min + 0.35, z_max=r.z_min + 0.35)
    out = add_clutter(dataclasses.replace(scene, room=narrow), cam, rng, n=30)
    for o in out.objects[len(scene.objects):]:
        fp = o.footprint()
        assert (fp[:, 0] <= narrow.x_max + 1e-6).all() and (fp[:, 1] <= narrow.z_max + 1e-6).all()


def test_dataset_skips_a_seed_whose_layout_placed_nothing(tmp_path, monkeypatch):
    import seethrough_pgm.synth.dataset as D
    from seethrough_pgm.synth.scenes import LayoutError

    real, calls = D.sample_image, []

    def flaky(seed, **kw):
        calls.append(seed)
        if len(calls) == 2:
            raise LayoutError("layout rows placed nothing")
        return real(seed, **kw)

    monkeypatch.setattr(D, "sample_image", flaky)
    m = write_dataset(tmp_path / "d", 3, seed=0, size=(64, 48), split="train", progress=False)
    seeds = [e["seed"] for e in m["files"]]
    assert len(seeds) == 3 and calls[1] not in seeds and seeds == [calls[0], *calls[2:4]]


def test_texture_sources_ship_with_scikit_image():
    grey, colour = texture_sources()
    assert len(grey) >= 3 and len(colour) >= 4
    assert all(np.abs(g).max() <= 1 for g in grey) and all(c.max() <= 1 for c in colour)


def test_dataset_records_the_generator(tmp_path):
    m = write_dataset(tmp_path / "d", 2, seed=0, size=(96, 72), split="train", progress=False,
                      generator="synth-2")
    assert m["generator_version"] == "synth-2"
    stored = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert stored["generator_version"] == "synth-2"
    ann = json.loads((tmp_path / "d" / stored["files"][0]["annotation"]).read_text())
    assert ann["generator"] == "synth-2"  # annotation extras are top-level keys
    assert GENERATORS == ("synth-1", "synth-2") and sampler("synth-1") is sample_image
    with pytest.raises(ValueError, match="unknown generator"):
        write_dataset(tmp_path / "e", 1, generator="synth-9", progress=False)


def test_cli_generator_flag(tmp_path, capsys):
    from seethrough_pgm.cli import main

    with pytest.raises(SystemExit) as e:
        main(["synth", "--n", "1", "--out", str(tmp_path / "x"), "--generator", "synth-9"])
    assert e.value.code == 2
    assert main(["synth", "--n", "1", "--size", "96x72", "--out", str(tmp_path / "y"),
                 "--generator", "synth-2", "--quiet"]) == 0
    assert json.loads((tmp_path / "y" / "manifest.json").read_text())["generator_version"] == "synth-2"


def test_public_names_exist():
    from seethrough_pgm.synth import distractors, looks

    for m in (looks, distractors):
        assert m.__all__ and all(hasattr(m, n) for n in m.__all__), m.__name__
