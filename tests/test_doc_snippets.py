"""Every ```python block of README.md and docs/*.md runs as written.

Each snippet runs on its own (a fresh namespace, its own empty working folder), so none leans on
another's variables; the snippets of one page share a subprocess (one import of the package
per page, and a solver a snippet registers stays out of this test session's registry).

A snippet may be skipped only for a reason its first line states for the reader:
``# needs ../shared ...`` (the optional real data beside the checkout, see README "Real data")
skips it where that folder is absent.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from seethrough_pgm.paths import shared_dir

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TIMEOUT_S = 600  # per page, on a loaded 2-core machine
NEEDS_SHARED = "# needs ../shared"
_BLOCK = re.compile(r"^```python\n(.*?)^```", flags=re.S | re.M)


def python_blocks(text: str) -> list[tuple[int, str]]:
    """``(line, code)`` of every ```python block, ``line`` the 1-based line of the fence."""
    return [(text[: m.start()].count("\n") + 1, m.group(1)) for m in _BLOCK.finditer(text)]


def _snippets() -> list[tuple[Path, int, str]]:
    return [(p, line, code) for p in PAGES for line, code in python_blocks(p.read_text())]


SNIPPETS = _snippets()

# one subprocess per page runs its snippets in turn; writes {line: {"ok", "error", "seconds"}}
_RUNNER = r"""
import json, os, sys, time, traceback
spec = json.loads(sys.stdin.read())
out = {}
for i, (line, code) in enumerate(spec["snippets"]):
    d = os.path.join(spec["work"], f"line{line}")
    os.makedirs(d)
    os.chdir(d)
    t = time.perf_counter()
    try:
        exec(compile(code, f"{spec['page']}:{line}", "exec"), {"__name__": "__main__"})
        out[line] = {"ok": True, "error": "", "seconds": time.perf_counter() - t}
    except BaseException:
        out[line] = {"ok": False, "error": traceback.format_exc(), "seconds": time.perf_counter() - t}
with open(spec["result"], "w") as f:
    json.dump(out, f)
"""


def _skip_reason(code: str) -> str | None:
    first = code.lstrip().splitlines()[0] if code.strip() else ""
    if first.startswith(NEEDS_SHARED):
        d = shared_dir()
        if d is None or not (d / "data").is_dir():
            return f"needs ../shared/data (absent): {first.lstrip('# ')}"
    return None


@pytest.fixture(scope="module")
def page_results(tmp_path_factory):
    """Runs a page's snippets once (on the first of its tests) and keeps the results."""
    cache: dict[Path, dict] = {}

    def results(page: Path) -> dict:
        if page not in cache:
            work = tmp_path_factory.mktemp(page.stem)
            run = [(line, code) for p, line, code in SNIPPETS
                   if p == page and _skip_reason(code) is None]
            spec = {"page": str(page.relative_to(ROOT)), "snippets": run,
                    "work": str(work), "result": str(work / "result.json")}
            env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
            r = subprocess.run([sys.executable, "-c", _RUNNER], input=json.dumps(spec),
                               env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
            res = work / "result.json"
            if not res.is_file():
                pytest.fail(f"{spec['page']}: the snippet runner died (exit {r.returncode}):\n"
                            f"{r.stdout[-2000:]}\n{r.stderr[-3000:]}")
            cache[page] = {int(k): v for k, v in json.loads(res.read_text()).items()}
        return cache[page]

    return results


def test_pages_have_snippets():
    pages = {p.name for p, _, _ in SNIPPETS}
    assert {"README.md", "factors.md", "solvers.md", "inference.md"} <= pages
    assert len(SNIPPETS) >= 20


def test_skips_are_few():
    skipped = [f"{p.name}:{line}" for p, line, code in SNIPPETS
               if code.lstrip().startswith(NEEDS_SHARED)]
    assert len(skipped) <= 2, f"snippets that may skip: {skipped}"


@pytest.mark.slow
@pytest.mark.parametrize(("page", "line", "code"), SNIPPETS,
                         ids=[f"{p.relative_to(ROOT)}:{line}" for p, line, _ in SNIPPETS])
def test_snippet_runs(page, line, code, page_results):
    reason = _skip_reason(code)
    if reason:
        pytest.skip(reason)
    r = page_results(page)[line]
    assert r["ok"], f"{page.relative_to(ROOT)}:{line} fails as written:\n{r['error']}"
