"""Build the API reference of ``factors``, ``solvers`` and ``seethrough_pgm`` from their
numpydoc docstrings, as HTML pages (pdoc, the ``docs`` extra).

    python3 -m pip install -e ".[docs]"
    python3 scripts/build_api_docs.py [--out build/api]     # then open build/api/index.html

One page per public module (``_private`` modules left out, as pdoc does). The old import paths
kept for users' scripts (``seethrough_pgm.camera`` and the like, modules that rebind
``sys.modules[__name__]``) are aliases of their new modules: they get no page of their own, and
the index lists them with the module they stand for. ``tests/test_api_docs.py`` builds the
reference into a temporary folder and checks the pages (``docs/api.md``).
"""

from __future__ import annotations

import argparse
import html
import os
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("factors", "solvers", "seethrough_pgm")
ALIASES_PAGE = "aliases.html"


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def alias_modules(root: Path = ROOT) -> dict[str, str]:
    """Old import path -> the module it stands for (what ``import old.path`` returns)."""
    out = {}
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            text = p.read_text()
            if "sys.modules[__name__]" not in text:
                continue
            target = "?"
            for line in text.splitlines():  # from seethrough_pgm.world import camera as _module
                w = line.split()
                if len(w) >= 4 and w[0] == "from" and w[2] == "import" and "_module" in w:
                    target = f"{w[1]}.{w[3]}"
            out[module_name(p, root)] = target
    return out


def public_modules(root: Path = ROOT) -> list[str]:
    """Every module of the three packages but the private ones (a ``_name`` part), the
    ``__main__`` scripts and the aliases."""
    aliases = alias_modules(root)
    out = []
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            name = module_name(p, root)
            if name in aliases or any(s.startswith("_") for s in name.split(".")):
                continue
            out.append(name)
    return out


def build(out: Path) -> list[Path]:
    """Write the reference into ``out``; returns the module pages written."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    sys.path.insert(0, str(ROOT))
    import pdoc
    import pdoc.render

    aliases = alias_modules()
    pdoc.render.configure(docformat="numpy", show_source=False, search=True,
                          footer_text="seethrough-pgm API reference (scripts/build_api_docs.py)")
    with warnings.catch_warnings():  # a package's spec already added some of its submodules
        warnings.filterwarnings("ignore", message="The module specification")
        pdoc.pdoc(*public_modules(), output_directory=out)
    rows = "\n".join(
        f'<tr><td><code>{html.escape(a)}</code></td><td><a href="{t.replace(".", "/")}.html">'
        f"<code>{html.escape(t)}</code></a></td></tr>" for a, t in sorted(aliases.items()))
    (out / ALIASES_PAGE).write_text(
        "<!doctype html><meta charset='utf-8'><title>Old import paths</title>"
        "<h1>Old import paths</h1><p>Kept for users' scripts: each is the module it names "
        "(the same object, so its names and monkeypatching work as before).</p>"
        f"<table><tr><th>old path</th><th>module</th></tr>{rows}</table>\n")
    return sorted(p for p in out.rglob("*.html")
                  if p.name not in ("index.html", "search.js", ALIASES_PAGE))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "api", help="output folder")
    args = ap.parse_args(argv)
    pages = build(args.out)
    print(f"{len(pages)} module pages in {args.out}/ (index.html, {ALIASES_PAGE})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
