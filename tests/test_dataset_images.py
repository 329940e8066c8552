"""Images of a dataset folder go through the caps of seethrough_pgm.images: a decompression
bomb among them is one line and exit 2 in `evaluate` and `train-keypoints`, before any work."""

from __future__ import annotations

import shutil
import struct
import zlib

import pytest

from seethrough_pgm.cli import main


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _bomb_png(side: int) -> bytes:
    """A valid PNG header declaring side x side RGB pixels, with a few bytes of data."""
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 64))
            + _chunk(b"IEND", b""))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from seethrough_pgm.synth.dataset import write_dataset

    root = tmp_path_factory.mktemp("dsimg") / "test"
    write_dataset(root, 2, seed=3, size=(64, 48), split="test", progress=False)
    return root


@pytest.fixture(params=[40_000, 2**31 - 1])
def bombed(dataset, tmp_path, request):
    bad = tmp_path / "bombed"
    shutil.copytree(dataset, bad)
    (bad / "images" / "00001.png").write_bytes(_bomb_png(request.param))
    return bad


def _one_line(capsys, *words):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, err
    return err


def test_evaluate_refuses_a_bomb_in_the_dataset(bombed, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["evaluate", "--data", str(bombed), "--methods", "detector", "--out", str(out),
                 "--quiet"]) == 2
    _one_line(capsys, "--data", "00001.png", "bomb")
    assert not (out / "cache").exists()  # refused before any image ran


def test_train_keypoints_refuses_a_bomb_in_the_dataset(bombed, tmp_path, capsys):
    out = tmp_path / "w.pt"
    assert main(["train-keypoints", "--data", str(bombed), "--out", str(out), "--epochs", "1",
                 "--threads", "1", "--no-progress", "--cache", str(tmp_path / "cache")]) == 2
    _one_line(capsys, "00001.png", "bomb")
    assert not out.exists() and not list((tmp_path).glob("cache/kpdata_*"))


def test_train_keypoints_refuses_a_truncated_image(dataset, tmp_path, capsys):
    bad = tmp_path / "truncated"
    shutil.copytree(dataset, bad)
    p = bad / "images" / "00000.png"
    p.write_bytes(p.read_bytes()[:200])  # the header is fine, the data is cut
    assert main(["train-keypoints", "--data", str(bad), "--out", str(tmp_path / "w.pt"), "--epochs", "1",
                 "--threads", "1", "--no-progress", "--cache", str(tmp_path / "cache")]) == 2
    _one_line(capsys, "00000.png")


def test_synth_dataset_reader_applies_the_caps(dataset, bombed):
    from seethrough_pgm.images import ImageError
    from seethrough_pgm.synth.dataset import SynthDataset

    ok = SynthDataset(dataset)
    img = ok.image(0)
    assert img.shape == (48, 64, 3) and img.dtype.name == "uint8"
    assert ok.depth(0).shape == (48, 64) and ok.mask(0).shape == (48, 64)
    ds = SynthDataset(bombed)
    ds.image(0)
    with pytest.raises(ImageError, match="bomb"):
        ds.image(1)


def test_synth_refuses_sizes_no_reader_takes(tmp_path, capsys):
    for size in ("8x8", "200x16"):
        assert main(["synth", "--n", "1", "--size", size, "--out", str(tmp_path / "o"), "--quiet"]) == 2
        _one_line(capsys, "--size", size)
    assert not (tmp_path / "o").exists()
