"""The core's layering (docs/design.md): each subpackage imports only from the layers below it
and from itself, and no modules import each other in a circle. Read from the source with ast, so
an import inside a function counts as much as one at the top of a file."""
from __future__ import annotations

import ast
from pathlib import Path

from support import REPO

CORE = REPO / "core"
# lowest first; a package may import from itself and from the packages before it
LAYERS = ["errors", "io", "body", "synth", "fit", "track", "app"]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _type_only(tree: ast.AST) -> set[int]:
    """ids of the import nodes under `if TYPE_CHECKING:` (annotations only, never run)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING":
            out |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return out


def _imports(path: Path, source: str | None = None, run_time: bool = False) -> list[tuple[int, str]]:
    """(line, absolute module) of every import of a core module in `path` (its text: `source`,
    default read from the file), names included as submodules where they are ones
    (`from ..body import poses` -> core.body.poses). run_time: leave out the imports under
    `if TYPE_CHECKING:`."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = []
    text = path.read_text() if source is None else source
    tree = ast.parse(text, str(path))
    skip = _type_only(tree) if run_time else set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "core"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "core":
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                as_path = REPO / Path(*sub.split("."))
                is_module = as_path.with_suffix(".py").exists() or (as_path / "__init__.py").exists()
                out.append((node.lineno, sub if is_module else target))
    return out


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def _graph(run_time: bool = False) -> dict[str, list[tuple[int, str]]]:
    return {_module_name(p): _imports(p, run_time=run_time) for p in sorted(CORE.rglob("*.py"))}


def test_every_core_module_is_in_a_layer():
    stray = [m for m in _graph() if m not in ("core", "core.__main__") and _layer(m) is None]
    assert not stray, f"core modules outside the layers {LAYERS}: {stray}"


def test_no_core_module_imports_from_a_higher_layer():
    bad = []
    for module, imports in _graph().items():
        here = _layer(module)
        if here is None:
            continue
        for line, target in imports:
            there = _layer(target)
            if there is not None and LAYERS.index(there) > LAYERS.index(here):
                bad.append(f"{module}:{line} imports {target} ({there} is above {here})")
    assert not bad, "\n".join(bad)


def test_no_import_circles():
    """Among the imports that run: one under `if TYPE_CHECKING:` (for an annotation) is no circle."""
    graph = _graph(run_time=True)
    edges = {m: sorted({t for _, t in imps if t in graph and t != m}) for m, imps in graph.items()}
    # a package's __init__ is imported by its modules' imports; only module-to-module edges count
    edges = {m: [t for t in ts if not (REPO / Path(*t.split(".")) / "__init__.py").exists()]
             for m, ts in edges.items()}
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in edges[m]:
            if state.get(t) == 1:
                cycles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t, stack + [t])
        state[m] = 2

    for m in edges:
        if m not in state:
            visit(m, [m])
    assert not cycles, "import circles:\n" + "\n".join(cycles)


def test_the_rule_sees_a_violation():
    """The checker itself: an io module importing the tracker would be caught."""
    fake = CORE / "io" / "probe.py"          # never written: its text is given
    hits = [t for _, t in _imports(fake, "def f():\n    from ..track import tracker\n")]
    assert hits == ["core.track.tracker"]
    assert LAYERS.index(_layer(hits[0])) > LAYERS.index(_layer(_module_name(fake)))
