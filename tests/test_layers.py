"""The package's layering, read from the import graph (issue "the house").

Each module of ``seethrough_pgm``, ``factors`` and ``solvers`` belongs to one layer; it imports
only modules of its own layer or of lower ones, and the sibling groups of a layer (``keypoints``
and ``synth``) never import each other. Internal imports sit at the top of a file; inside a
function only in the CLI's lazy subcommands. Old import paths kept for users are aliases
(``sys.modules[__name__] = ...``) that nothing inside the package imports. Old paths keep every
public name they had (``legacy_public_names.json``, recorded before the refactoring).
"""

from __future__ import annotations

import ast
import importlib
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("factors", "solvers", "seethrough_pgm")
MAX_LINES = 800

# Low to high. A layer is a tuple of sibling groups; a group is a tuple of module prefixes.
LAYERS: tuple[tuple[tuple[str, ...], ...], ...] = (
    (("factors",),),
    (("solvers",),),
    (("seethrough_pgm.paths", "seethrough_pgm.atomic", "seethrough_pgm.images"),),
    (("seethrough_pgm.world",),),
    (("seethrough_pgm.objects", "seethrough_pgm.export"),),
    (("seethrough_pgm.keypoints",), ("seethrough_pgm.synth",)),
    (("seethrough_pgm.candidates",),),
    (("seethrough_pgm.inference",),),
    (("seethrough_pgm.pipeline",),),
    (("seethrough_pgm.camera_estimation", "seethrough_pgm.evaluation.metrics",
      "seethrough_pgm.evaluation.measures"),),
    (("seethrough_pgm.baselines",),),
    (("seethrough_pgm.evaluation",),),
    (("seethrough_pgm.cli",),),
)
# The package root (``__version__`` only) may be imported from anywhere.
FREE = {"seethrough_pgm"}
# Where an internal import inside a function is allowed: the CLI's lazy subcommands, and the
# solver registry's plugins (a solver module loads when it is first asked for).
LAZY_OK = ("seethrough_pgm.cli", "solvers")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def source_files() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            out[module_name(p)] = p
    return out


FILES = source_files()


def is_alias(path: Path) -> bool:
    """A compatibility module: its body rebinds ``sys.modules[__name__]``."""
    return "sys.modules[__name__]" in path.read_text()


def place(mod: str) -> tuple[int, int]:
    """(layer, group) of a module: the longest matching prefix wins."""
    best, where = -1, None
    for li, layer in enumerate(LAYERS):
        for gi, group in enumerate(layer):
            for prefix in group:
                if (mod == prefix or mod.startswith(prefix + ".")) and len(prefix) > best:
                    best, where = len(prefix), (li, gi)
    if where is None:
        raise KeyError(mod)
    return where


def resolve(importer: str, node: ast.ImportFrom | ast.Import) -> list[str]:
    """Internal modules an import statement loads (``from a import b`` -> ``a.b`` if a module)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            base = importer.split(".")
            if not FILES[importer].name == "__init__.py":
                base = base[:-1]
            base = base[: len(base) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
        else:
            target = node.module or ""
        names = [f"{target}.{a.name}" if f"{target}.{a.name}" in FILES else target
                 for a in node.names]
    return [n for n in names if n.split(".")[0] in PACKAGES]


class _Imports(ast.NodeVisitor):
    """Internal imports of a module, each with whether it sits inside a function. Imports
    under ``if TYPE_CHECKING:`` are type-only and skipped."""

    def __init__(self, name: str):
        self.name, self.depth, self.found = name, 0, []

    def visit_FunctionDef(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef
    visit_Lambda = visit_FunctionDef

    def visit_If(self, node):
        t = node.test
        if (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
                isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"):
            for n in node.orelse:
                self.visit(n)
            return
        self.generic_visit(node)

    def visit_Import(self, node):
        for t in resolve(self.name, node):
            self.found.append((node.lineno, t, self.depth > 0))

    visit_ImportFrom = visit_Import


def imports(name: str) -> list[tuple[int, str, bool]]:
    v = _Imports(name)
    v.visit(ast.parse(FILES[name].read_text()))
    return v.found


def real_modules() -> list[str]:
    return [m for m, p in FILES.items() if not is_alias(p) and m not in FREE]


def test_every_module_has_a_layer():
    missing = []
    for m in real_modules():
        try:
            place(m)
        except KeyError:
            missing.append(m)
    assert not missing, f"modules outside every layer (add them to LAYERS): {missing}"


def test_imports_go_down_the_layers():
    bad = []
    for m in real_modules():
        lm, gm = place(m)
        for line, t, _ in imports(m):
            if t in FREE or t not in FILES and t.rsplit(".", 1)[0] not in FILES:
                continue
            target = t if t in FILES else t.rsplit(".", 1)[0]
            if is_alias(FILES[target]) or target in FREE:
                continue  # old paths: test_nothing_inside_imports_an_old_path
            lt, gt = place(target)
            if lt > lm or (lt == lm and gt != gm):
                bad.append(f"{FILES[m].relative_to(ROOT)}:{line} imports {t}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_nothing_inside_imports_an_old_path():
    aliases = {m for m, p in FILES.items() if is_alias(p)}
    bad = [f"{FILES[m].relative_to(ROOT)}:{line} imports the old path {t}"
           for m in real_modules() for line, t, _ in imports(m) if t in aliases]
    assert not bad, "\n".join(bad)


def test_internal_imports_at_the_top():
    bad = [f"{FILES[m].relative_to(ROOT)}:{line} imports {t} inside a function"
           for m in real_modules() if not m.startswith(LAZY_OK)
           for line, t, inner in imports(m) if inner]
    assert not bad, "\n".join(bad)


def test_no_module_over_the_limit():
    long = {str(p.relative_to(ROOT)): n for m, p in FILES.items()
            if m.startswith("seethrough_pgm") and (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_factors_and_solvers_know_nothing_of_the_application():
    bad = [f"{FILES[m].relative_to(ROOT)}:{line} imports {t}"
           for m in FILES if m.split(".")[0] in ("factors", "solvers")
           for line, t, _ in imports(m) if t.startswith("seethrough_pgm")]
    assert not bad, "\n".join(bad)


LEGACY = json.loads((Path(__file__).parent / "legacy_public_names.json").read_text())


@pytest.mark.parametrize("path", sorted(LEGACY))
def test_old_import_paths_keep_their_names(path):
    mod = importlib.import_module(path)
    lost = [n for n in LEGACY[path] if not hasattr(mod, n)]
    assert not lost, f"{path} lost {lost}"


def test_the_layer_checker_sees_a_violation(tmp_path, monkeypatch):
    # the checker itself: an upward import and an inner import are both reported
    fake = tmp_path / "seethrough_pgm" / "world" / "fake.py"
    fake.parent.mkdir(parents=True)
    fake.write_text("from seethrough_pgm.pipeline import SeeThrough\n"
                    "def f():\n    from seethrough_pgm import images\n")
    monkeypatch.setitem(FILES, "seethrough_pgm.world.fake", fake)
    found = imports("seethrough_pgm.world.fake")
    assert [(t, inner) for _, t, inner in found] == [
        ("seethrough_pgm.pipeline", False), ("seethrough_pgm.images", True)]
    assert place("seethrough_pgm.world.fake") < place("seethrough_pgm.pipeline")
