"""The API reference builds from the docstrings (``scripts/build_api_docs.py``, pdoc): a page per
public module, the old import paths listed with the modules they stand for (``docs/api.md``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("build_api_docs", ROOT / "scripts" / "build_api_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_aliases_and_public_modules_are_told_apart():
    b = _script()
    aliases = b.alias_modules()
    assert aliases.get("seethrough_pgm.camera") == "seethrough_pgm.world.camera"
    mods = b.public_modules()
    assert {"factors", "solvers", "seethrough_pgm.pipeline", "seethrough_pgm.world.camera"} <= set(mods)
    assert not set(mods) & set(aliases)
    assert not [m for m in mods if any(p.startswith("_") for p in m.split("."))]


@pytest.mark.slow
def test_api_reference_builds(tmp_path):
    b = _script()
    pages = b.build(tmp_path)
    want = {tmp_path / (m.replace(".", "/") + ".html") for m in b.public_modules()}
    missing = sorted(str(p.relative_to(tmp_path)) for p in want if not p.is_file())
    assert not missing, f"modules without a page: {missing}"
    assert set(pages) >= want and (tmp_path / "index.html").is_file()
    # the docstrings are there, numpydoc sections rendered as sections
    pipeline = (tmp_path / "seethrough_pgm" / "pipeline.html").read_text()
    assert "SeeThrough" in pipeline and ">Parameters</h6>" in pipeline
    assert "FactorGraph" in (tmp_path / "factors.html").read_text()
    assert "Camera" in (tmp_path / "seethrough_pgm" / "world" / "camera.html").read_text()
    aliases = (tmp_path / b.ALIASES_PAGE).read_text()
    for old, new in b.alias_modules().items():
        assert f"<code>{old}</code>" in aliases and f"<code>{new}</code>" in aliases
