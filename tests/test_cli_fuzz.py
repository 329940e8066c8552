"""Property test: every command, fed generated files and flags, exits 0 or 2, never a traceback.

Hypothesis writes images (valid, tiny, grey, truncated, garbage, decompression-bomb headers,
JSON where an image belongs), camera / scene / intrinsics / UAI files (valid and broken in
generated ways), numbers (non-finite, negative, huge, valid) and output paths (fresh,
existing file, under a file, unwritable, wrong extension), then runs the command in a worker
process under a 4 GB address-space limit. Each case must finish within 60 s with exit 0, or
exit 2 with one line on stderr; a traceback, another exit code, a crash or a hang fails with
the generated argv in the message. Examples are few per command (derandomized, so the same
cases run every time) and most are refused within milliseconds.
"""

from __future__ import annotations

import json
import os
import re
import select
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
CASE_TIMEOUT_S = 60
_BAR = re.compile(r"\d+%\|.*\|\s*\d+/\d+ \[")
MEMORY_LIMIT = 4 << 30

# The worker runs cases in-process (imports are paid once) and answers one JSON line each.
_WORKER = r"""
import contextlib, io, json, resource, sys, time, traceback
resource.setrlimit(resource.RLIMIT_AS, (MEMLIMIT, MEMLIMIT))
from seethrough_pgm.cli import main
out = sys.stdout
for line in sys.stdin:
    argv = json.loads(line)
    o, e = io.StringIO(), io.StringIO()
    tb = None
    t = time.perf_counter()
    try:
        with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
            rc = main(argv)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:
        rc, tb = -1, traceback.format_exc()
    out.write(json.dumps({"rc": rc, "stderr": e.getvalue()[-4000:], "tb": tb,
                          "wall": time.perf_counter() - t}) + "\n")
    out.flush()
""".replace("MEMLIMIT", str(MEMORY_LIMIT))


class Worker:
    def __init__(self, cwd: Path) -> None:
        self.cwd = cwd
        self.proc = None
        self.log = open(cwd / "worker.log", "a")  # the worker's own stderr, for a crash

    def crash_log(self) -> str:
        self.log.flush()
        return (self.cwd / "worker.log").read_text()[-2000:]

    def _start(self) -> None:
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(ROOT),
                   MPLBACKEND="Agg")
        self.proc = subprocess.Popen([sys.executable, "-c", _WORKER], cwd=self.cwd, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.log, text=True)

    def run(self, argv: list[str]) -> dict:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.proc.stdin.write(json.dumps(argv) + "\n")
        self.proc.stdin.flush()
        # import time on the first case is not the case's: allow it on top
        ready, _, _ = select.select([self.proc.stdout], [], [], CASE_TIMEOUT_S + 30)
        if not ready:
            self.close()
            return {"rc": "timeout", "stderr": "", "tb": None, "wall": CASE_TIMEOUT_S}
        line = self.proc.stdout.readline()
        if not line:
            code = self.proc.wait()
            self.proc = None
            return {"rc": f"worker died ({code})", "stderr": self.crash_log(), "tb": None, "wall": 0.0}
        return json.loads(line)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None

    def __del__(self) -> None:
        self.log.close()


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    w = Worker(tmp_path_factory.mktemp("cwd"))
    yield w
    w.close()


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A scratch folder; each example gets a fresh subfolder."""
    return tmp_path_factory.mktemp("fuzz")


_counter = iter(range(10**9))


def _case_dir(base: Path) -> Path:
    d = base / f"c{next(_counter)}"
    d.mkdir()
    return d


def check(worker: Worker, argv: list[str]) -> dict:
    r = worker.run(argv)
    try:
        _verdict(r, argv)
    except AssertionError as exc:
        if not os.environ.get("SEETHROUGH_FUZZ_COLLECT"):
            raise
        r["failure"] = str(exc)[:3000]  # survey mode: log every failing case, fail none
    if os.environ.get("SEETHROUGH_FUZZ_LOG"):  # to see what was generated and how it ended
        with open(os.environ["SEETHROUGH_FUZZ_LOG"], "a") as f:
            f.write(json.dumps({"argv": argv, "rc": r["rc"], "wall": round(r["wall"], 2),
                                "stderr": r["stderr"][-300:], "failure": r.get("failure")}) + "\n")
    return r


def _verdict(r: dict, argv: list[str]) -> None:
    shown = " ".join(argv)
    assert r["tb"] is None, f"traceback for: seethrough {shown}\n{r['tb']}"
    assert "Traceback" not in r["stderr"], f"traceback on stderr for: seethrough {shown}\n{r['stderr']}"
    assert r["rc"] in (0, 2), f"exit {r['rc']} for: seethrough {shown}\nstderr: {r['stderr'][-800:]}"
    assert r["wall"] < CASE_TIMEOUT_S, f"{r['wall']:.0f} s for: seethrough {shown}"
    if r["rc"] == 2:  # progress bars (tqdm, \r-separated) are not messages
        lines = [ln for ln in re.split(r"[\r\n]", r["stderr"]) if ln.strip() and not _BAR.search(ln)]
        assert len(lines) == 1, f"{len(lines)} stderr lines for exit 2: seethrough {shown}\n{r['stderr']}"


# ---------------------------------------------------------------- file makers
def _png_bytes(a: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _bomb_png(w: int, h: int) -> bytes:
    """A valid PNG header declaring w x h RGB pixels, with a few bytes of data."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 64))
            + _chunk(b"IEND", b""))


GOOD_IMAGES = ("png", "jpeg", "folder")
BAD_IMAGES = ("grey", "tiny", "truncated", "garbage", "empty", "bomb", "json", "missing", "wide")


@st.composite
def image_file(draw, d: Path, good: bool = True, size=(160, 120)):
    """(path, (W, H)): a file where an image is expected (a usable one if ``good``)."""
    from PIL import Image

    kind = draw(st.sampled_from(GOOD_IMAGES if good else BAD_IMAGES))
    W, H = size
    # smooth colour ramps: noise photos are valid too but cost the candidate stage ~35 s
    c0, c1 = (np.array(draw(st.tuples(*[st.integers(0, 255)] * 3)), float) for _ in range(2))
    t = np.linspace(0, 1, W)[None, :, None] * np.ones((H, 1, 1))
    rgb = (c0 * (1 - t) + c1 * t).astype(np.uint8)
    p = d / f"img{next(_counter)}"
    if kind in ("png", "truncated"):
        p = p.with_suffix(".png")
        data = _png_bytes(rgb)
        if kind == "truncated":
            data = data[: max(8, int(len(data) * draw(st.floats(0.05, 0.95))))]
        p.write_bytes(data)
    elif kind == "jpeg":
        p = p.with_suffix(".jpg")
        Image.fromarray(rgb).save(p, quality=80)
    elif kind == "grey":
        p = p.with_suffix(".png")
        Image.fromarray(rgb[..., 0]).save(p)
    elif kind == "tiny":
        p = p.with_suffix(".png")
        w, h = draw(st.integers(1, 20)), draw(st.integers(1, 20))
        Image.fromarray(rgb[:h, :w]).save(p)
        W, H = w, h
    elif kind == "wide":
        p = p.with_suffix(".png")
        Image.fromarray(np.zeros((16, 4000, 3), np.uint8)).save(p)
        W, H = 4000, 16
    elif kind == "garbage":
        p = p.with_suffix(draw(st.sampled_from([".png", ".jpg", ".tif", ".webp"])))
        p.write_bytes(draw(st.binary(min_size=1, max_size=300)))
    elif kind == "empty":
        p = p.with_suffix(".png")
        p.write_bytes(b"")
    elif kind == "bomb":
        p = p.with_suffix(".png")
        side = draw(st.sampled_from([12_000, 40_000, 100_000, 2**31 - 1]))
        p.write_bytes(_bomb_png(side, side))
        W, H = side, side
    elif kind == "json":
        p = p.with_suffix(".png")
        p.write_text(json.dumps({"schema": "seethrough.scene", "objects": []}))
    elif kind == "folder":
        p.mkdir()
        Image.fromarray(rgb).save(p / "a.png")
    # "missing": nothing written
    return str(p), (W, H)


_CAM = None


def _camera(W, H):
    from seethrough_pgm.camera import Camera

    return Camera.look(height_m=1.8, pitch_deg=15, width=max(1, W), height=max(1, H))


@st.composite
def camera_file(draw, d: Path, size, good: bool = True):
    kind = draw(st.sampled_from(["valid", "annotation"] if good else
                                ["other_size", "missing_key", "singular", "nan", "huge",
                                 "not_rotation", "list", "garbage", "image", "deep", "big_int"]))
    W, H = size if size and size[0] < 30000 else (160, 120)
    doc = _camera(min(W, 4000), min(H, 4000)).to_dict()
    p = d / f"cam{next(_counter)}.json"
    if kind == "other_size":
        doc["width"] += 2
    elif kind == "missing_key":
        del doc[draw(st.sampled_from(["width", "height", "K", "R", "t"]))]
    elif kind == "singular":
        doc["K"][0][0] = draw(st.sampled_from([0.0, -500.0, 1e-300]))
    elif kind == "nan":
        p.write_text(json.dumps(doc).replace(str(doc["t"][1]), "NaN", 1))
        return str(p)
    elif kind == "huge":
        doc[draw(st.sampled_from(["width", "height"]))] = draw(st.sampled_from([1e308, 10**12, -3, 0]))
    elif kind == "not_rotation":
        doc["R"] = [[2, 0, 0], [0, 1, 0], [0, 0, 1]]
    elif kind == "list":
        doc = [doc]
    elif kind == "annotation":
        doc = {"schema": "seethrough.annotation", "version": 1, "camera": doc}
    elif kind == "garbage":
        p.write_bytes(draw(st.binary(max_size=100)))
        return str(p)
    elif kind == "image":
        p.write_bytes(_png_bytes(np.zeros((20, 20, 3), np.uint8)))
        return str(p)
    elif kind == "deep":
        p.write_text("[" * 100_000 + "]" * 100_000)
        return str(p)
    elif kind == "big_int":
        p.write_text(json.dumps(doc).replace(str(doc["width"]), "9" * 5000, 1))
        return str(p)
    p.write_text(json.dumps(doc))
    return str(p)


@st.composite
def k_file(draw, d: Path, size, good: bool = True):
    W, H = size if size and size[0] < 30000 else (160, 120)
    f = draw(st.sampled_from([200.0, 150.0] if good else
                             [0.0, -100.0, float("nan"), float("inf"), 1e-300, 1e300]))
    K = [[f, 0, W / 2], [0, abs(f) if f == f else f, H / 2], [0, 0, 1]]
    kind = draw(st.sampled_from(["matrix", "commas"] if good else
                                ["matrix", "2x3", "4x4", "text", "binary", "lower", "last_row", "empty"]))
    p = d / f"K{next(_counter)}.txt"
    if kind == "2x3":
        K = K[:2]
    elif kind == "4x4":
        K = [r + [0] for r in K] + [[0, 0, 0, 1]]
    elif kind == "lower":
        K[1][0] = 5.0
    elif kind == "last_row":
        K[2] = [0, 0, 0]
    if kind == "text":
        p.write_text("fx fy cx\n1 2 3\n")
    elif kind == "binary":
        p.write_bytes(draw(st.binary(min_size=1, max_size=200)))
    elif kind == "empty":
        p.write_text("")
    else:
        sep = ", " if kind == "commas" else " "
        p.write_text("\n".join(sep.join(repr(float(v)) for v in r) for r in K) + "\n")
    return str(p)


def _scene_doc(n: int, scale: float = 1.0, z: float = 4.0, model_id: str | None = None):
    from seethrough_pgm.synth.models import model_from_id  # noqa: F401 (model ids below are real)

    mid = model_id or "chair/four_leg_solid/1103782594"
    objs = [{"class": "chair", "model_id": mid, "style": "four_leg_solid",
             "pose": {"x": 0.3 * (i % 7) - 1.0, "z": z + 0.3 * (i // 7), "theta": 0.1 * i, "s": scale},
             "dims": [0.5, 0.9, 0.5]} for i in range(n)]
    return {"schema": "seethrough.scene", "version": 1, "layout": "", "seed": None, "room": None,
            "objects": objs}


@st.composite
def scene_file(draw, d: Path, good: bool = True):
    kind = draw(st.sampled_from(["valid", "near_big"] if good else
                                ["many", "bad_model", "huge_coord", "big_scale", "negative_dims",
                                 "image", "garbage", "not_list", "mockup_no_score"]))
    p = d / f"scene{next(_counter)}.json"
    if kind == "valid":
        doc = _scene_doc(draw(st.integers(0, 5)))
    elif kind == "many":
        doc = _scene_doc(draw(st.sampled_from([257, 600, 3000])))
    elif kind == "near_big":
        doc = _scene_doc(draw(st.sampled_from([1, 30])), scale=draw(st.sampled_from([5.0, 50.0, 100.0])),
                         z=1.0)
    elif kind == "bad_model":
        doc = _scene_doc(1, model_id=draw(st.sampled_from(
            ["chair/four_leg_solid/" + "9" * 40, "chair/bogus/1", "", "x" * 1000, "chair/four_leg_solid/-1"])))
    elif kind == "huge_coord":
        doc = _scene_doc(1)
        doc["objects"][0]["pose"]["x"] = draw(st.sampled_from([1e308, 1e6, -1e300]))
    elif kind == "big_scale":
        doc = _scene_doc(1, scale=draw(st.sampled_from([1e6, 1e-300, 101.0])))
    elif kind == "negative_dims":
        doc = _scene_doc(1)
        doc["objects"][0]["dims"] = [0.5, -1, 1e308]
    elif kind == "not_list":
        doc = {"schema": "seethrough.scene", "version": 1, "objects": {"a": 1}}
    elif kind == "mockup_no_score":
        doc = _scene_doc(1)
        doc["schema"] = "seethrough.mockup"
    elif kind == "image":
        p.write_bytes(_png_bytes(np.zeros((20, 20, 3), np.uint8)))
        return str(p)
    else:
        p.write_bytes(draw(st.binary(max_size=200)))
        return str(p)
    p.write_text(json.dumps(doc))
    return str(p)


@st.composite
def out_dir(draw, d: Path, good: bool = True):
    kind = draw(st.sampled_from(["fresh", "nested", "existing"] if good else
                                ["file", "under_file", "unwritable", "empty"]))
    if kind == "fresh":
        return str(d / "out")
    if kind == "nested":
        return str(d / "a" / "b" / "out")
    if kind == "existing":
        (d / "exists").mkdir(exist_ok=True)
        return str(d / "exists")
    if kind == "empty":
        return ""
    f = d / "afile"
    f.write_text("x")
    if kind == "file":
        return str(f)
    if kind == "under_file":
        return str(f / "sub")
    return "/proc/seethrough-fuzz/out"  # cannot be created, root or not


@st.composite
def out_file(draw, d: Path, suffixes, good: bool = True, skip=()):
    """An output file path; ``skip``: bad kinds that are valid for this flag (any extension)."""
    kind = draw(st.sampled_from(["good"] if good else
                                [k for k in ("bad_ext", "no_ext", "folder", "under_file", "unwritable",
                                             "empty") if k not in skip]))
    name = "o" + draw(st.sampled_from(suffixes))
    if kind == "good":
        return str(d / name)
    if kind == "bad_ext":
        return str(d / ("o" + draw(st.sampled_from([".xyz", ".exe", ".json.gz", ".PNG~"]))))
    if kind == "no_ext":
        return str(d / "o")
    if kind == "folder":
        (d / "dir.png").mkdir(exist_ok=True)
        return str(d / "dir.png")
    if kind == "empty":
        return ""
    f = d / "afile"
    f.write_text("x")
    if kind == "under_file":
        return str(f / name)
    return "/proc/seethrough-fuzz/" + name


#: Numbers no numeric flag should take: each command's own bad values are added to these.
BAD_NUMBERS = ("nan", "inf", "-inf", "-1", "1e308", "-1e308", "abc", "")


class Case:
    """Builds one argv in which at most one part (``broken``) is bad, so deep paths run too."""

    def __init__(self, data, parts: tuple[str, ...]) -> None:
        self.data = data
        self.broken = data.draw(st.sampled_from((None, *parts)), label="broken")

    def good(self, part: str) -> bool:
        return self.broken != part

    def draw(self, strategy):
        return self.data.draw(strategy)

    def flag(self, flag: str, good_values, bad_values=(), p: float = 0.4) -> list[str]:
        """``[flag=value]``: a bad value where this flag is the broken part, else maybe a good one."""
        if not self.good(flag):
            bad = tuple(bad_values) + BAD_NUMBERS
            return [f"{flag}={self.draw(st.sampled_from(bad))}"]
        if good_values and self.draw(st.floats(0, 1)) <= p:
            return [f"{flag}={self.draw(st.sampled_from(tuple(good_values)))}"]
        return []


# No shrinking: the failure message already names the generated argv, and shrinking a
# command line costs minutes.
SETTINGS = dict(deadline=None, derandomize=True, database=None,
                phases=[Phase.explicit, Phase.reuse, Phase.generate],
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])


# ---------------------------------------------------------------- commands of the system
@settings(max_examples=30, **SETTINGS)
@given(data=st.data())
def test_run(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("image", "image2", "--out", "--camera", "--intrinsics", "--pitch", "--height-m",
                    "--iterations", "--solver", "--method", "--classes", "--config", "--weights"))
    img, size = c.draw(image_file(d, c.good("image")))
    argv = ["run", img]
    if c.draw(st.booleans()) or not c.good("image2"):
        argv.append(c.draw(image_file(d, c.good("image2")))[0])
    argv += ["--out", c.draw(out_dir(d, c.good("--out")))]
    cam = c.draw(st.sampled_from(["--camera", "--intrinsics", "none"]))
    if cam == "--camera" or not c.good("--camera"):
        argv += ["--camera", c.draw(camera_file(d, size, c.good("--camera")))]
    elif cam == "--intrinsics" or not c.good("--intrinsics") or not c.good("--pitch"):
        argv += ["--intrinsics", c.draw(k_file(d, size, c.good("--intrinsics")))]
        argv += c.flag("--pitch", ("10", "-5"), ("90", "-90", "200"))
    argv += c.flag("--height-m", ("1.6",), ("0", "60"), p=0.2)
    argv += c.flag("--iterations", ("1", "2"), ("0", "-3", "1000", "99999999999"), p=0.2)
    argv += c.flag("--solver", ("icm",), ("bogus",), p=0.2)
    argv += c.flag("--method", ("no-pairwise",), ("bogus",), p=0.2)
    argv += c.flag("--classes", (), (",", "unicorn"))
    for flag in ("--config", "--weights"):
        if not c.good(flag):
            argv += [flag, c.draw(st.sampled_from([c.draw(scene_file(d, False)), img, str(d), str(d / "none")]))]
    check(worker, argv)


@settings(max_examples=30, **SETTINGS)
@given(data=st.data())
def test_camera(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("image", "--K", "--height-m", "--fov-deg", "--seed", "--out", "--figure", "--report"))
    img, size = c.draw(image_file(d, c.good("image")))
    if img.endswith(tuple("0123456789")) and c.good("image"):  # a folder is no IMAGE here
        img = str(next(Path(img).iterdir()))
    argv = ["camera", img]
    if not c.good("--K") or c.draw(st.booleans()):
        argv += ["--K", c.draw(k_file(d, size, c.good("--K")))]
    argv += c.flag("--height-m", ("1.5",), ("0", "60"))
    argv += c.flag("--fov-deg", ("70",), ("0", "180", "-10"))
    argv += c.flag("--seed", ("3",), ("99999999999999999999",))
    for flag, suffixes in (("--out", (".json",)), ("--figure", (".png",)), ("--report", (".json",))):
        if not c.good(flag) or c.draw(st.floats(0, 1)) < 0.3:
            argv += [flag, c.draw(out_file(d, suffixes, c.good(flag)))]
    check(worker, argv)


@settings(max_examples=30, **SETTINGS)
@given(data=st.data())
def test_render(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("SCENE", "CAMERA", "--out", "--size", "--seed", "--depth", "--mask", "--annotation",
                    "--keypoints"))
    size = c.draw(st.sampled_from([(160, 120), (64, 48)]))
    scene = c.draw(scene_file(d, c.good("SCENE")) if c.good("SCENE") or c.draw(st.booleans())
                   else st.builds(lambda t: t[0], image_file(d, True)))
    camera = c.draw(camera_file(d, size, c.good("CAMERA")) if c.good("CAMERA") or c.draw(st.booleans())
                    else st.builds(lambda t: t[0], image_file(d, True)))
    argv = ["render", scene, camera, "--out", c.draw(out_file(d, (".png", ".jpg"), c.good("--out")))]
    argv += c.flag("--size", ("64x48", "200x100"), ("0x0", "8192x8192", "axb", "-5x10", "99999999999x2"))
    argv += c.flag("--seed", ("3",), ("99999999999999999999",))
    for flag, suffixes in (("--depth", (".png",)), ("--mask", (".png",)), ("--annotation", (".json",)),
                           ("--keypoints", (".png",))):
        if not c.good(flag) or c.draw(st.floats(0, 1)) < 0.2:
            argv += [flag, c.draw(out_file(d, suffixes, c.good(flag)))]
    if c.draw(st.booleans()):
        argv.append("--plain")
    check(worker, argv)


@settings(max_examples=8, **SETTINGS)
@given(data=st.data())
def test_demo(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("--out", "--seed", "--family", "--solver", "--weights"))
    if c.broken is None:  # a valid demo is the whole pipeline: covered by its own tests
        c.broken = "--seed"
    argv = ["demo", "--out", c.draw(out_dir(d, c.good("--out")))]
    argv += c.flag("--seed", ("4",), ("99999999999999999999999",))
    argv += c.flag("--family", ("dining",), ("bogus",))
    argv += c.flag("--solver", ("icm",), ("bogus",))
    if not c.good("--weights"):
        argv += ["--weights", c.draw(st.sampled_from([c.draw(scene_file(d, True)),
                                                      c.draw(image_file(d, True))[0], str(d / "none.pt")]))]
    check(worker, argv)


def test_usage_error_is_one_line(worker, base):
    """argparse's own errors (unknown flag) are one line with exit 2 too."""
    r = worker.run(["--definitely-not-a-flag"])
    assert r["rc"] == 2 and r["tb"] is None
    assert len(r["stderr"].strip().splitlines()) == 1


# ---------------------------------------------------------------- other engineers' commands
UAI_GOOD = "MARKOV\n3\n2 2 3\n3\n1 0\n2 0 1\n2 1 2\n2\n 0.2 0.8\n4\n 1 2 3 4\n6\n 1 1 2 2 3 3\n"
UAI_BAD = (
    "MARKOV\n1\n100000000\n1\n1 0\n100000000\n",  # 22 bytes that declare a 1e8-entry table
    "MARKOV\n2\n2 2\n1\n2 0 1\n3\n 1 2 3\n",  # table shorter than declared
    "MARKOV\n1\n-2\n0\n",
    "MARKOV\n2\n2 2\n1\n2 0 5\n4\n 1 2 3 4\n",  # variable out of range
    "BAYES\n1\n2\n1\n1 0\n2\n nan 1\n",
    "MARKOV\n99999999999999999999\n",
    "NOTAFORMAT\n",
    "",
)


@st.composite
def uai_file(draw, d: Path, good: bool = True):
    p = d / f"m{next(_counter)}.uai"
    if good:
        p.write_text(UAI_GOOD)
    else:
        kind = draw(st.sampled_from(["text", "text", "binary", "image", "missing"]))
        if kind == "text":
            p.write_text(draw(st.sampled_from(UAI_BAD)))
        elif kind == "binary":
            p.write_bytes(draw(st.binary(min_size=1, max_size=200)))
        elif kind == "image":
            p.write_bytes(_png_bytes(np.zeros((20, 20, 3), np.uint8)))
    return str(p)


@st.composite
def data_dir(draw, d: Path):
    """A dataset folder that is not one (these commands' valid runs train or evaluate for minutes)."""
    kind = draw(st.sampled_from(["missing", "empty", "file", "bad_manifest", "images_only", "bomb"]))
    p = d / f"data{next(_counter)}"
    if kind == "empty":
        p.mkdir()
    elif kind == "file":
        p.write_text("x")
    elif kind == "bad_manifest":
        p.mkdir()
        (p / "manifest.json").write_text(draw(st.sampled_from(['{"version": 99}', "[", '{"files": 3}'])))
    elif kind == "images_only":
        (p / "images").mkdir(parents=True)
        (p / "images" / "a.png").write_bytes(_png_bytes(np.zeros((20, 20, 3), np.uint8)))
    elif kind == "bomb":  # a dataset's layout, its one image a decompression bomb
        for sub in ("images", "annotations"):
            (p / sub).mkdir(parents=True)
        side = draw(st.sampled_from([40_000, 2**31 - 1]))  # beyond the caps (12000 is within)
        (p / "images" / "00000.png").write_bytes(_bomb_png(side, side))
        (p / "annotations" / "00000.json").write_text(json.dumps({"schema": "seethrough.annotation"}))
    return str(p)


@settings(max_examples=16, **SETTINGS)
@given(data=st.data())
def test_solve(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("MODEL", "--solver", "--time-limit", "--param"))
    if data.draw(st.floats(0, 1)) < 0.1:
        check(worker, ["solve", "--list"])
        return
    argv = ["solve", c.draw(uai_file(d, c.good("MODEL")))]
    argv += c.flag("--solver", ("icm", "bruteforce", "hybrid"), ("bogus",), p=0.8)
    argv += c.flag("--time-limit", ("1", "0.5"), ("0",))
    if not c.good("--param"):
        argv += ["--param", c.draw(st.sampled_from(["x", "=1", "seed=nan", "bogus_key=3", "seed=-1"]))]
    if c.draw(st.booleans()):
        argv.append("--json")
    check(worker, argv)


@settings(max_examples=20, **SETTINGS)
@given(data=st.data())
def test_bench_solvers(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("--family", "--sizes", "--solvers", "--time-limit", "--repeats", "--memory-mb",
                    "--workers", "--seeds", "--out"))
    fam = "chairs" if c.good("--family") else c.draw(st.sampled_from(
        ["bogus", f"uai:{d / 'none'}", f"scenes:{d / 'none'}", "uai:", "random:x"]))
    argv = ["bench-solvers", "--family", fam, "--out", c.draw(out_dir(d, c.good("--out"))), "--no-plots"]
    argv += ["--sizes", "10" if c.good("--sizes") else c.draw(st.sampled_from(["0", "abc", "10,-5", ",", "1e12"]))]
    argv += ["--solvers", "icm" if c.good("--solvers") else c.draw(st.sampled_from(["bogus", ",", "icm,bogus"]))]
    argv += c.flag("--time-limit", ("0.5",), ("0",), p=1.0)
    argv += c.flag("--repeats", ("1",), ("0",), p=1.0)
    argv += c.flag("--memory-mb", (), ("0",))
    argv += c.flag("--workers", (), ("0", "100000"))
    argv += c.flag("--seeds", ("0", "1,2"), (",", "0,-1", "99999999999999999999999"))
    check(worker, argv)


@settings(max_examples=30, **SETTINGS)
@given(data=st.data())
def test_synth(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("--n", "--seed", "--out", "--size", "--layouts", "--bin-quota"))
    argv = ["synth", c.flag("--n", ("1", "2"), ("0", "1.5", "99999999999"), p=1.0)[0],
            "--out", c.draw(out_dir(d, c.good("--out"))), "--quiet"]
    argv += c.flag("--seed", ("3",), ("99999999999999999999",), p=0.3)
    argv += c.flag("--size", ("64x48",), ("0x0", "axb", "99999x99999", "8x8", "640x16"), p=1.0)
    if not c.good("--layouts"):
        v = c.draw(st.sampled_from(["bogus", "", ",", "dining,bogus"]))
        argv += [f"--layouts={v}"] if c.draw(st.booleans()) else ["--layouts", v]
    elif c.draw(st.booleans()):
        argv += ["--layouts", "dining"]
    argv += c.flag("--bin-quota", ("3",), ("0",))
    check(worker, argv)


@settings(max_examples=30, **SETTINGS)
@given(data=st.data())
def test_evaluate(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("--methods", "--out", "--cache", "--limit", "--minutes", "--shard", "--tau-j",
                    "--tau-theta", "--gallery", "--order-seed", "--config"))
    argv = ["evaluate", "--data", c.draw(data_dir(d)), "--out", c.draw(out_dir(d, c.good("--out")))]
    if not c.good("--cache"):
        argv += ["--cache", c.draw(out_dir(d, False))]
    argv += c.flag("--methods", ("seethrough",), ("bogus", ",", "seethrough,bogus"))
    argv += c.flag("--limit", ("1",), ("0",))
    argv += c.flag("--minutes", (), ("0",))
    argv += c.flag("--shard", ("0/1",), ("2/1", "a/b", "0/0", "1/-1"))
    argv += c.flag("--tau-j", (), ("2", "1"))
    argv += c.flag("--tau-theta", (), ("0", "181"))
    argv += c.flag("--gallery", ("0", "2"), ("1000",))
    argv += c.flag("--order-seed", ("3",), ("99999999999999999999",))
    if not c.good("--config"):
        argv += ["--config", c.draw(scene_file(d, False))]
    check(worker, argv)


@settings(max_examples=25, **SETTINGS)
@given(data=st.data())
def test_fit_prior(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("--scenes", "--seed", "--heldout-seed", "--out", "--components", "--max-distance",
                    "--heldout", "--classes", "--figure", "--report", "--reg-covar"))
    argv = ["fit-prior", "--out", c.draw(out_file(d, (".json",), c.good("--out")))]
    argv += c.flag("--scenes", ("20",), ("0",), p=1.0)
    argv += c.flag("--seed", ("1",), ("4294967296",))
    argv += c.flag("--heldout-seed", (), ("99999999999999999999",))
    argv += c.flag("--components", ("2",), ("0",))
    argv += c.flag("--reg-covar", ("0.05",), ("0", "1e6"))
    argv += c.flag("--max-distance", ("2",), ("0", "1e6"))
    argv += c.flag("--heldout", ("0",), ("0.5", "-3"), p=1.0)
    argv += c.flag("--classes", (), ("chair", "chair,unicorn", ","))
    for flag, suffixes in (("--figure", (".png",)), ("--report", (".json",))):
        if not c.good(flag) or c.draw(st.floats(0, 1)) < 0.2:
            argv += [flag, c.draw(out_file(d, suffixes, c.good(flag)))]
            if c.good(flag) and flag == "--report":  # o.json is --out's name
                argv[-1] = str(d / "report.json")
    check(worker, argv)


@settings(max_examples=20, **SETTINGS)
@given(data=st.data())
def test_fit_template(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("--n", "--seed", "--variance", "--keypointnet", "--out", "--report"))
    argv = ["fit-template", "--cls", "chair", "--out", c.draw(out_file(d, (".json",), c.good("--out")))]
    argv += c.flag("--n", ("40",), ("0", "1"), p=1.0)
    argv += c.flag("--seed", ("2",), ("99999999999999999999",))
    argv += c.flag("--variance", ("0.9",), ("0", "1.5"))
    if not c.good("--report") or c.draw(st.floats(0, 1)) < 0.2:
        argv += ["--report", c.draw(out_file(d, (".json",), c.good("--report")))
                 if not c.good("--report") else str(d / "report.json")]
    if not c.good("--keypointnet"):
        if c.draw(st.booleans()):
            argv += ["--source", "keypointnet"]
        argv += ["--keypointnet", c.draw(data_dir(d))]
    check(worker, argv)


@settings(max_examples=30, **SETTINGS)
@given(data=st.data())
def test_train(worker, base, data):
    d = _case_dir(base)
    cmd = data.draw(st.sampled_from(["train-keypoints", "train-detector"]))
    c = Case(data, ("--out", "--minutes", "--batch-size", "--lr", "--seed", "--checkpoint", "--cache",
                    "--epochs" if cmd == "train-keypoints" else "--total-images",
                    "--threads" if cmd == "train-detector" else "--input-size"))
    argv = [cmd, "--data", c.draw(data_dir(d)), "--out", c.draw(out_file(d, (".pt",), c.good("--out"))),
            "--no-progress"]
    if c.good("--epochs"):  # --epochs and --minutes exclude each other
        argv += c.flag("--minutes", ("0.05",), ("0",), p=1.0)
    else:
        argv += c.flag("--epochs", (), ("0", "1.5"))
    if cmd == "train-detector":
        argv += c.flag("--total-images", ("100",), ("0",))
        argv += c.flag("--threads", ("1",), ("0", "100000"))
    else:
        argv += c.flag("--input-size", ("64x48",), ("0x0", "axb", "63x48"))
    argv += c.flag("--batch-size", ("4",), ("0",))
    argv += c.flag("--lr", ("0.001",), ("0", "1e6"))
    argv += c.flag("--seed", ("1",), ("99999999999999999999",))
    if not c.good("--checkpoint"):
        argv += ["--checkpoint", c.draw(out_file(d, (".ckpt",), False, skip=("bad_ext", "no_ext")))]
    if not c.good("--cache"):
        argv += ["--cache", c.draw(out_dir(d, False))]
    check(worker, argv)


@settings(max_examples=20, **SETTINGS)
@given(data=st.data())
def test_tune(worker, base, data):
    d = _case_dir(base)
    c = Case(data, ("--scenes", "--trials", "--minutes", "--params", "--seed", "--out"))
    argv = ["tune", "--data", c.draw(data_dir(d)), "--out", c.draw(out_file(d, (".json",), c.good("--out"))),
            "--quiet"]
    argv += c.flag("--scenes", ("2",), ("0",), p=1.0)
    argv += c.flag("--trials", ("1",), ("0",), p=1.0)
    argv += c.flag("--minutes", (), ("0",))
    argv += c.flag("--params", (), ("bogus", ",", "tau_m,bogus"))
    argv += c.flag("--seed", ("1",), ("4294967296",))
    check(worker, argv)


# The inputs these commands once answered with a traceback (exit 1), each now refused up front
# with exit 2 and one line naming the flag; the strategies above draw them too, this pins them.
FORMER_FAILURES = (
    ("bench-solvers", "--out", "{file}"),
    ("bench-solvers", "--out", "{file}/sub"),
    ("synth", "--out", "{file}/sub"),
    ("synth", "--out", "/proc/seethrough-fuzz/out"),
    ("synth", "--layouts=", None),
    ("synth", "--out=", None),
    ("fit-prior", "--seed=-1", None),
    ("fit-prior", "--reg-covar=-1", None),
    ("fit-prior", "--reg-covar=nan", None),
    ("fit-prior", "--reg-covar=inf", None),
    ("fit-prior", "--reg-covar=-1e308", None),
    ("fit-prior", "--report", "{dir}.png"),
    ("fit-prior", "--report", "{dir}.json"),
    ("fit-prior", "--report", "/proc/seethrough-fuzz/o.json"),
    ("fit-prior", "--figure", "{file}/o.png"),
    ("fit-template", "--out", "{file}/o.json"),
    ("fit-template", "--out", "{dir}.png"),
    ("fit-template", "--out", "{dir}.json"),
    ("fit-template", "--out", "/proc/seethrough-fuzz/o.json"),
    ("fit-template", "--report", "/proc/seethrough-fuzz/o.json"),
    ("fit-template", "--out=", None),
    ("fit-prior", "--report", "{d}/o.json"),  # --out's file: the report would replace the prior
    ("fit-template", "--report", "{d}/o.json"),
)
_BASE_ARGV = {
    "bench-solvers": ["--family", "chairs", "--out", "{d}/out", "--no-plots", "--sizes", "10",
                      "--solvers", "icm", "--time-limit=0.5", "--repeats=1"],
    "synth": ["--n=2", "--out", "{d}/out", "--quiet", "--seed=3", "--size=64x48"],
    "fit-prior": ["--out", "{d}/o.json", "--scenes=20", "--components=2", "--heldout=0"],
    "fit-template": ["--cls", "chair", "--out", "{d}/o.json", "--n=40", "--variance=0.9"],
}


@pytest.mark.parametrize("cmd,flag,value", FORMER_FAILURES, ids=lambda v: str(v))
def test_former_failures_are_refused(worker, base, cmd, flag, value):
    d = _case_dir(base)
    (d / "afile").write_text("x")
    for name in ("adir.png", "adir.json"):
        (d / name).mkdir()
    argv = [cmd] + [a.format(d=d) for a in _BASE_ARGV[cmd]]
    name = flag.split("=")[0]
    given = [flag] if value is None else [flag, value.format(file=d / "afile", dir=d / "adir", d=d)]
    if name in argv:  # replace the base's value of the flag
        i = argv.index(name)
        del argv[i:i + 2]
    argv += given
    before = sorted(os.listdir(worker.cwd))
    r = check(worker, argv)
    assert r["rc"] == 2 and name in r["stderr"], f"seethrough {' '.join(argv)}: {r['stderr']}"
    assert sorted(os.listdir(worker.cwd)) == before  # nothing written into the working folder
    assert not any(p.name not in ("afile", "adir.png", "adir.json") for p in d.iterdir()), \
        f"seethrough {' '.join(argv)} wrote {sorted(p.name for p in d.iterdir())}"


def test_every_command_is_driven():
    """A new command needs its strategy here: the commands drawn above are all there are."""
    from seethrough_pgm.cli import _command_modules

    driven = {"run", "camera", "render", "demo", "solve", "bench-solvers", "synth", "evaluate",
              "fit-prior", "fit-template", "train-keypoints", "train-detector", "tune"}
    assert {m.NAME for m in _command_modules()} == driven
