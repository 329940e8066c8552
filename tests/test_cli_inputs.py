"""Bad input to ``run``, ``camera``, ``render`` and ``demo``: exit 2, one line, before the work.

Also the caps (image pixels, scene objects, render size), and large photos: reduced as they
are read while the mockup's camera and the overlay stay in the input's pixels.
"""

from __future__ import annotations

import json
import os
import struct
import zlib

import numpy as np
import pytest
from conftest import FAKE_CAM_ARGS, FAKE_POSES
from PIL import Image

from seethrough_pgm import images
from seethrough_pgm.camera import Camera
from seethrough_pgm.cli import main

CAM = Camera.look(**FAKE_CAM_ARGS)
POSES = np.array(FAKE_POSES)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def header_png(path, w: int, h: int):
    """A PNG whose header declares w x h RGB pixels and whose data is a few bytes."""
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                     + _chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _chunk(b"IEND", b""))
    return path


def _image(path, size=(160, 120), value=128):
    Image.fromarray(np.full((size[1], size[0], 3), value, np.uint8)).save(path)
    return path


def _camera_json(path, cam=CAM):
    path.write_text(json.dumps(cam.to_dict()))
    return path


def _k_file(path, K):
    path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in K) + "\n")
    return str(path)


def cli(argv) -> int:
    """``main(argv)``'s exit code, argparse's usage errors (SystemExit) included."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def one_error(capsys, *needles):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def no_model(monkeypatch):
    """Loading the pipeline is the expensive work: reaching it fails the test."""
    from seethrough_pgm.pipeline import SeeThrough

    def refuse(self, *a, **kw):
        raise AssertionError("the pipeline was built before the input was refused")

    monkeypatch.setattr(SeeThrough, "__init__", refuse)


# ---------------------------------------------------------------- large photos
def test_upscaled_image_keeps_the_inputs_pixels(tmp_path, fake_detector, monkeypatch):
    """A 2x photo is read at the working size; mockup camera and overlay are the big image's."""
    monkeypatch.setattr(images, "WORKING_MAX_SIDE", 160)
    big = tmp_path / "big.png"
    Image.fromarray(np.full((120, 160, 3), 128, np.uint8)).resize((320, 240), Image.NEAREST).save(big)
    big_cam = CAM.resized(320, 240)
    cam = _camera_json(tmp_path / "cam.json", big_cam)
    out = tmp_path / "out"
    assert main(["run", str(big), "--camera", str(cam), "--out", str(out)]) == 0
    assert fake_detector.seen == [(120, 160, 3)]  # the pipeline saw the working image
    d = json.loads((out / "mockup.json").read_text())
    assert Camera.from_dict(d["camera"]) == big_cam
    assert d["inference"]["working_size"] == [160, 120]
    xs = sorted(o["pose"]["x"] for o in d["objects"])
    assert len(xs) == 2 and xs == pytest.approx([-0.35, 0.35], abs=0.08)  # the 3D result holds
    # boxes drawn through the mockup's camera land on the big image where the chairs are
    from seethrough_pgm.mockup import SceneMockup

    m = SceneMockup.load(out / "mockup.json")
    uv_big = m.camera.project(m.objects[0].keypoints_3d)
    uv_small = CAM.project(m.objects[0].keypoints_3d)
    assert np.allclose(uv_big, (uv_small + 0.5) * 2 - 0.5, atol=1e-6)
    with Image.open(out / "overlay.png") as im:  # 2x magnified below 500 px, as for any input
        assert im.size == (640, 480)


def test_same_image_without_reduction_gives_the_same_objects(tmp_path, fake_detector):
    img = _image(tmp_path / "a.png")
    out = tmp_path / "out"
    assert main(["run", str(img), "--camera", str(_camera_json(tmp_path / "c.json")), "--out", str(out)]) == 0
    d = json.loads((out / "mockup.json").read_text())
    assert "working_size" not in d["inference"] and Camera.from_dict(d["camera"]) == CAM


@pytest.mark.parametrize("fmt", ["PNG", "JPEG"])
def test_reduction_as_read_keeps_pixel_centres(tmp_path, fmt):
    """A bright block lands where Camera.resized says, through JPEG's draft path too."""
    W, H = 4000, 3000
    a = np.zeros((H, W, 3), np.uint8)
    a[600:700, 1000:1100] = 255
    p = tmp_path / ("big.png" if fmt == "PNG" else "big.jpg")
    Image.fromarray(a).save(p, quality=95) if fmt == "JPEG" else Image.fromarray(a).save(p)
    small, size = images.read_image(p, max_side=1600)
    assert size == (W, H) and small.shape == (1200, 1600, 3)
    w = small[..., 0].astype(float)
    ys, xs = np.mgrid[0:1200, 0:1600]
    centre = np.array([(xs * w).sum(), (ys * w).sum()]) / w.sum()
    s = 1600 / W
    expect = (np.array([1049.5, 649.5]) + 0.5) * s - 0.5
    assert np.allclose(centre, expect, atol=0.25)


def test_fifty_megapixel_photo_is_read_reduced(tmp_path):
    p = tmp_path / "50mpx.jpg"
    Image.new("RGB", (8660, 5780), (90, 120, 150)).save(p, quality=80)
    assert images.image_size(p) == (8660, 5780)
    small, size = images.read_image(p, max_side=images.WORKING_MAX_SIDE)
    assert size == (8660, 5780) and max(small.shape[:2]) == images.WORKING_MAX_SIDE


def test_pixel_caps_from_the_header(tmp_path, capsys, no_model):
    assert images.image_size(header_png(tmp_path / "ok.png", 8700, 5800)) == (8700, 5800)  # 50.5 Mpx
    for w, h, needle in ((12_300, 12_300, "Mpx"), (100_000, 100_000, "decompression bomb"),
                         (40_000, 4_000, "longest side"), (15, 100, "at least"), (4000, 16, "times the shorter")):
        p = header_png(tmp_path / f"h{w}x{h}.png", w, h)
        assert main(["run", str(p), "--out", str(tmp_path / "out")]) == 2
        one_error(capsys, "IMAGE:", p.name, needle)
        assert main(["camera", str(p)]) == 2
        one_error(capsys, "IMAGE:", needle)
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- images of every kind
def test_bad_images_refused_before_the_pipeline(tmp_path, capsys, no_model):
    good = _image(tmp_path / "good.png")
    data = _image(tmp_path / "t.png", value=7).read_bytes()
    cases = {  # a truncated file's header is fine: see test_truncated_image_mid_folder
        "cut.png": (data[:30], "not a readable image"),
        "garbage.jpg": (os.urandom(300), "not a readable image"),
        "empty.png": (b"", "not a readable image"),
        "scene.png": (json.dumps({"schema": "seethrough.scene"}).encode(), "not a readable image"),
    }
    for name, (blob, needle) in cases.items():
        (tmp_path / name).write_bytes(blob)
        # the bad image is second: it is refused from its header before the first is processed
        rc = main(["run", str(good), str(tmp_path / name), "--out", str(tmp_path / name.replace(".", "_"))])
        assert rc == 2
        one_error(capsys, name, needle)
    Image.fromarray(np.zeros((40, 60), np.uint8)).save(tmp_path / "grey.png")
    assert main(["run", str(tmp_path / "grey.png"), "--out", str(tmp_path / "o")]) == 2
    one_error(capsys, "grey")


def test_truncated_image_mid_folder(tmp_path, capsys, fake_detector):
    folder = tmp_path / "photos"
    folder.mkdir()
    _image(folder / "a.png")
    data = _image(tmp_path / "t.png", value=7).read_bytes()
    (folder / "b.png").write_bytes(data[: len(data) // 2])
    cam = _camera_json(tmp_path / "c.json")
    assert main(["run", str(folder), "--camera", str(cam), "--out", str(tmp_path / "out")]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
    assert len(err) == 1 and "b.png" in err[0] and "cannot decode" in err[0]
    assert (tmp_path / "out" / "a" / "mockup.json").is_file()  # the first result was kept


def test_images_are_read_one_at_a_time(tmp_path, fake_detector, monkeypatch):
    """Image k+1 is decoded only after image k's results are on disk."""
    folder = tmp_path / "photos"
    folder.mkdir()
    for name in ("a", "b"):
        _image(folder / f"{name}.png")
    out = tmp_path / "out"
    seen = []
    real = images.read_image

    def spy(path, *a, **kw):
        seen.append((path.name, sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
                     if out.exists() else []))
        return real(path, *a, **kw)

    monkeypatch.setattr(images, "read_image", spy)
    cam = _camera_json(tmp_path / "c.json")
    assert main(["run", str(folder), "--camera", str(cam), "--out", str(out)]) == 0
    assert seen == [("a.png", []), ("b.png", ["a"])]


# ---------------------------------------------------------------- cameras and numbers
K_GOOD = [[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]]


@pytest.mark.parametrize("K, needle", [
    ([[0.0, 0, 80], [0, 200, 60], [0, 0, 1]], "fx=0"),
    ([[-200.0, 0, 80], [0, 200, 60], [0, 0, 1]], "fx=-200"),
    ([[200.0, 0, 80], [0, 200, 60]], "3x3"),
    ([[200.0, 0, 80, 0], [0, 200, 60, 0], [0, 0, 1, 0]], "3x3"),
    ([[float("nan"), 0, 80], [0, 200, 60], [0, 0, 1]], "non-finite"),
    ([[200.0, 0, 80], [0, 200, 60], [0, 0, 0]], "last row"),
    ([[1e-300, 0, 80], [0, 1e-300, 60], [0, 0, 1]], "singular"),
    ([[200.0, 0, 80], [5, 200, 60], [0, 0, 1]], "upper triangular"),
])
def test_bad_intrinsics(tmp_path, capsys, no_model, K, needle):
    img = _image(tmp_path / "a.png")
    k = _k_file(tmp_path / "K.txt", K)
    assert main(["run", str(img), "--intrinsics", k, "--pitch", "10", "--out", str(tmp_path / "o")]) == 2
    one_error(capsys, "--intrinsics", needle)
    assert main(["camera", str(img), "--K", k]) == 2
    one_error(capsys, "--K", needle)


def test_intrinsics_files_of_the_wrong_kind(tmp_path, capsys, no_model):
    img = _image(tmp_path / "a.png")
    for name, blob, needle in (("bin.txt", bytes(range(256)) * 4, "not a text file"),
                               ("img.txt", img.read_bytes(), "not a text file"),
                               ("words.txt", b"fx fy cx\n", "not a numeric"),
                               ("big.txt", b"1 " * 40_000, "far smaller")):
        (tmp_path / name).write_bytes(blob)
        assert main(["run", str(img), "--intrinsics", str(tmp_path / name), "--out", str(tmp_path / "o")]) == 2
        one_error(capsys, needle)
    k = _k_file(tmp_path / "K.txt", K_GOOD)
    (tmp_path / "Kc.txt").write_text("# cam_K\n200, 0, 80\n0, 200, 60\n0, 0, 1\n")
    from seethrough_pgm.cli._checks import intrinsics_file

    assert np.array_equal(intrinsics_file(k, "--K"), intrinsics_file(str(tmp_path / "Kc.txt"), "--K"))


@pytest.mark.parametrize("flags, needle", [
    (["--pitch=nan"], "--pitch must be a finite number"),
    (["--pitch=90"], "--pitch must lie in (-90, 90)"),
    (["--pitch=-inf"], "--pitch must be a finite number"),
    (["--height-m=0"], "--height-m must lie in (0, 50]"),
    (["--height-m=-1.8"], "--height-m must lie in (0, 50]"),
    (["--height-m=inf"], "--height-m must be a finite number"),
    (["--iterations=0"], "--iterations must lie in [1, 100]"),
    (["--iterations=1000000"], "--iterations must lie in [1, 100]"),
    (["--iterations=x"], "invalid int value"),
    (["--classes=,"], "--classes"),
])
def test_bad_numbers(tmp_path, capsys, no_model, flags, needle):
    img = _image(tmp_path / "a.png")
    k = _k_file(tmp_path / "K.txt", K_GOOD)
    assert cli(["run", str(img), "--intrinsics", k, "--pitch", "10", *flags, "--out", str(tmp_path / "o")]) == 2
    one_error(capsys, needle)


def test_camera_command_numbers(tmp_path, capsys):
    img = _image(tmp_path / "a.png")
    for flags, needle in ((["--height-m=nan"], "--height-m"), (["--fov-deg=180"], "--fov-deg"),
                          (["--fov-deg=nan"], "--fov-deg"), (["--seed=-1"], "--seed")):
        assert main(["camera", str(img), *flags]) == 2
        one_error(capsys, needle)


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d.pop("K"), "camera.K: missing"),
    (lambda d: d.update(width=1e308), "width"),
    (lambda d: d.update(width=40_000), "largest image side"),
    (lambda d: d.update(width=20_000, height=20_000), "largest image"),
    (lambda d: d.update(R=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]), "rotation"),
    (lambda d: d["K"][0].__setitem__(0, 1e-300), "singular"),
    (lambda d: d.update(t="far"), "camera.t"),
])
def test_bad_camera_files(tmp_path, capsys, no_model, edit, needle):
    img = _image(tmp_path / "a.png")
    doc = CAM.to_dict()
    edit(doc)
    (tmp_path / "cam.json").write_text(json.dumps(doc))
    assert main(["run", str(img), "--camera", str(tmp_path / "cam.json"), "--out", str(tmp_path / "o")]) == 2
    one_error(capsys, "--camera", needle)


def test_files_of_the_wrong_kind(tmp_path, capsys, no_model):
    img = _image(tmp_path / "a.png")
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"schema": "seethrough.scene", "version": 1, "objects": []}))
    assert main(["run", str(img), "--camera", str(img), "--out", str(tmp_path / "o")]) == 2
    one_error(capsys, "--camera", "is a PNG image, not a JSON document")
    assert main(["run", str(scene), "--out", str(tmp_path / "o")]) == 2
    one_error(capsys, "IMAGE", "not a readable image")
    assert main(["render", str(img), str(_camera_json(tmp_path / "c.json")), "--out", str(tmp_path / "r.png")]) == 2
    one_error(capsys, "SCENE.json", "PNG image")
    assert main(["render", str(scene), str(img), "--out", str(tmp_path / "r.png")]) == 2
    one_error(capsys, "CAMERA.json", "PNG image")
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    assert main(["render", str(tmp_path / "deep.json"), str(img), "--out", str(tmp_path / "r.png")]) == 2
    one_error(capsys, "nested too deeply")


# ---------------------------------------------------------------- output paths
def test_unwritable_outputs_found_before_the_work(tmp_path, capsys, no_model):
    img = _image(tmp_path / "a.png")
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out, needle in ((afile, "exists and is not a folder"), (afile / "sub", "is a file"), ("", "empty path"),
                        ("/proc/seethrough-test/out", "cannot write")):
        assert main(["run", str(img), "--out", str(out)]) == 2
        one_error(capsys, "--out", needle)
        assert main(["demo", "--out", str(out)]) == 2
        one_error(capsys, "--out", needle)
    for flag in ("--out", "--figure", "--report"):
        ext = ".png" if flag == "--figure" else ".json"
        assert main(["camera", str(img), flag, str(afile / f"x{ext}")]) == 2
        one_error(capsys, flag, "is a file")
    if os.geteuid() != 0:  # root writes into read-only folders anyway; /proc above covers it
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            assert main(["run", str(img), "--out", str(ro / "out")]) == 2
            one_error(capsys, "--out", "cannot write")
        finally:
            ro.chmod(0o700)


def test_unknown_output_extensions(tmp_path, capsys):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"schema": "seethrough.scene", "version": 1, "objects": []}))
    cam = _camera_json(tmp_path / "c.json")
    for flags, needle in ((["--out", str(tmp_path / "r.xyz")], "--out"),
                          (["--out", str(tmp_path / "r")], "--out"),
                          (["--out", str(tmp_path / "r.png"), "--depth", str(tmp_path / "d.jpg")], "--depth"),
                          (["--out", str(tmp_path / "r.png"), "--annotation", str(tmp_path / "a.txt")],
                           "--annotation")):
        assert main(["render", str(scene), str(cam), *flags]) == 2
        one_error(capsys, needle, "extension")
    assert not list(tmp_path.glob("r*"))
    img = _image(tmp_path / "a.png")
    assert main(["camera", str(img), "--out", str(tmp_path / "cam.yaml")]) == 2
    one_error(capsys, "--out", "extension")


# ---------------------------------------------------------------- scene caps
def _scene(path, n, scale=1.0, z=4.0):
    objs = [{"class": "chair", "model_id": "chair/four_leg_solid/1103782594", "style": "four_leg_solid",
             "pose": {"x": 0.3 * (i % 7) - 1.0, "z": z + 0.3 * (i // 7), "theta": 0.1 * i, "s": scale},
             "dims": [0.5, 0.9, 0.5]} for i in range(n)]
    path.write_text(json.dumps({"schema": "seethrough.scene", "version": 1, "objects": objs}))
    return str(path)


def test_render_caps(tmp_path, capsys, monkeypatch):
    from seethrough_pgm.schema import MAX_SCENE_OBJECTS
    from seethrough_pgm.synth import render

    cam = _camera_json(tmp_path / "c.json")
    out = str(tmp_path / "r.png")
    assert main(["render", _scene(tmp_path / "many.json", MAX_SCENE_OBJECTS + 1), str(cam), "--out", out]) == 2
    one_error(capsys, f"at most {MAX_SCENE_OBJECTS}")
    assert main(["render", _scene(tmp_path / "one.json", 1), str(cam), "--out", out, "--size", "4000x3000"]) == 2
    one_error(capsys, "--size", "Mpx")
    big = Camera.look(width=4000, height=3000)
    assert main(["render", _scene(tmp_path / "one.json", 1), str(_camera_json(tmp_path / "b.json", big)),
                 "--out", out]) == 2
    one_error(capsys, "CAMERA.json", "Mpx")
    monkeypatch.setattr(render, "MAX_FRAGMENTS", 5_000)
    assert main(["render", _scene(tmp_path / "near.json", 3, scale=5.0, z=1.0), str(cam), "--out", out]) == 2
    one_error(capsys, "SCENE.json", "at most 5,000")
    assert not os.path.exists(out)


def test_config_and_weights_of_the_wrong_kind(tmp_path, capsys, no_model):
    img = _image(tmp_path / "a.png")
    for flag in ("--config", "--weights"):
        for bad in (tmp_path, img, tmp_path / "none.json"):
            assert main(["run", str(img), flag, str(bad), "--out", str(tmp_path / "o")]) == 2
            one_error(capsys, flag)
    assert main(["demo", "--weights", str(tmp_path), "--out", str(tmp_path / "d")]) == 2
    one_error(capsys, "--weights")
