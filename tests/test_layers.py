"""The house's layers, read from the code with ``ast``: no import cycle in ``violin_lightning/`` (function-level
imports and the parent packages an import runs included), the leaves import nothing of the package, the library
never imports a command, and nothing imports the package's own modules by a computed name."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = "violin_lightning"
#: Leaves: modules that import nothing of the package.
LEAVES = ("violin_lightning.config", "violin_lightning.errors")
#: Modules that may import only these of the package (a leaf over the leaves).
LOW = {"violin_lightning.checkpoint_io": {"violin_lightning.errors"}}


def modules(root: Path) -> dict[str, Path]:
    """``{dotted name: file}`` of every module under ``root/violin_lightning``."""
    out = {}
    for p in sorted((root / PKG).rglob("*.py")):
        parts = list(p.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]


def import_graph(root: Path) -> dict[str, set[str]]:
    """``{module: the package's modules it imports}``, every ``import`` and ``from ... import`` anywhere in the
    file (inside functions too). Importing ``a.b.c`` runs ``a`` and ``a.b`` as well, so those count as edges;
    ``from a.b import c`` counts ``a.b.c`` when it is a module."""
    mods = modules(root)

    def resolve(name: str) -> list[str]:
        return [p for p in _parents(name) if p in mods]

    graph: dict[str, set[str]] = {}
    for m, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        pkg = m if path.name == "__init__.py" else m.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name == PKG or a.name.startswith(PKG + "."):
                        deps.update(resolve(a.name))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                if not (mod == PKG or mod.startswith(PKG + ".")):
                    continue
                deps.update(resolve(mod))
                deps.update(f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in mods)
        # a module runs its own parents on import; they are not its dependencies in the sense of a cycle
        graph[m] = deps - set(_parents(m))
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in graph:
                    continue
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return sorted(out)


def test_the_package_has_no_import_cycle():
    found = cycles(import_graph(ROOT))
    assert found == [], "import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_a_cycle_added_to_the_package_is_found(tmp_path):
    """The same check on a copy of the package with one more import, from a leaf's dependant back up: it must
    report the cycle (so the test above cannot pass by finding nothing)."""
    import shutil

    shutil.copytree(ROOT / PKG, tmp_path / PKG, ignore=shutil.ignore_patterns("__pycache__", "conf"))
    assert cycles(import_graph(tmp_path)) == []
    errors = tmp_path / PKG / "checkpoint_io.py"
    errors.write_text(errors.read_text() + "\n\ndef _late():\n    from violin_lightning.models import "
                                           "audio_generator  # noqa\n")
    found = cycles(import_graph(tmp_path))
    assert len(found) == 1
    assert {"violin_lightning.checkpoint_io", "violin_lightning.models.audio_generator"} <= set(found[0])


def test_cycle_finder_on_small_graphs():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c"}}) == [["a", "b"], ["c", "d"]]


@pytest.mark.parametrize("leaf", LEAVES)
def test_leaves_import_nothing_of_the_package(leaf):
    assert import_graph(ROOT)[leaf] == set()


def test_checkpoint_io_sits_on_the_leaves():
    graph = import_graph(ROOT)
    for m, allowed in LOW.items():
        assert graph[m] <= allowed, f"{m} imports {sorted(graph[m] - allowed)}"


def test_the_library_never_imports_a_command():
    graph = import_graph(ROOT)
    cmd = f"{PKG}.commands"
    bad = {m: sorted(d for d in deps if d == cmd or d.startswith(cmd + ".")) for m, deps in graph.items()
           if not (m == cmd or m.startswith(cmd + "."))}  # fmt: skip
    assert {m: d for m, d in bad.items() if d} == {}


def test_every_console_script_is_a_command():
    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts and all(target.startswith(f"{PKG}.commands.") for target in scripts.values()), scripts


def test_no_import_by_computed_name():
    """``importlib.import_module`` and ``__import__`` would hide edges from the graph above."""
    for path in modules(ROOT).values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
                assert name not in ("import_module", "__import__"), f"{path}:{node.lineno}"


# ------------------------------------------------------------------ docs/design.md's layout is the tree


def design_rooms(root: Path) -> dict[str, set[str] | None]:
    """``{room: the rooms it may import}`` from the table of ``docs/design.md``'s "Layout" section (None: every
    room listed before it)."""
    text = (root / "docs" / "design.md").read_text()
    section = text.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    rooms: dict[str, set[str] | None] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("| `") else []
        if len(cells) == 3:
            may = cells[2]
            names = {c.strip().strip("`") for c in may.split(",")} if may.startswith("`") else set()
            rooms[cells[0].strip("`")] = None if may == "every room above" else names
    return rooms


def room_of(module: str, rooms) -> str | None:
    """The most specific room of ``rooms`` holding the dotted ``module`` (``data/cache.py``, ``data/synthetic/``)."""
    rel = module.split(".")[1:]
    for n in range(len(rel), 0, -1):
        for name in ("/".join(rel[:n]) + ".py", "/".join(rel[:n]) + "/"):
            if name in rooms and (name.endswith("/") or n == len(rel)):
                return name
    return None


def test_design_layout_lists_every_module_and_only_rooms_that_exist():
    rooms = design_rooms(ROOT)
    assert len(rooms) > 20
    missing = [r for r in rooms if not (ROOT / PKG / r.rstrip("/")).exists()]
    assert missing == [], f"docs/design.md names rooms that do not exist: {missing}"
    homeless = [m for m, p in modules(ROOT).items() if p.name != "__init__.py" and room_of(m, rooms) is None]
    homeless += [m for m, p in modules(ROOT).items() if p.name == "__init__.py" and m != PKG and room_of(m,
            rooms) is None
                 and not any(room_of(x, rooms) for x in modules(ROOT) if x.startswith(m + "."))]  # fmt: skip
    assert homeless == [], f"modules in no room of docs/design.md: {homeless}"


def layout_violations(root: Path) -> list[str]:
    """Every import of the package under ``root`` that its ``docs/design.md`` layout does not allow."""
    rooms = design_rooms(root)
    order = list(rooms)
    graph = import_graph(root)
    mods = modules(root)
    # package __init__ files with no import of their own are passed through on the way to a submodule
    empty = {m for m, deps in graph.items() if mods[m].name == "__init__.py" and not deps}
    bad = []
    for m, deps in graph.items():
        mine = room_of(m, rooms)
        if mine is None:
            continue
        allowed = rooms[mine]
        for d in deps - empty:
            theirs = room_of(d, rooms)
            if theirs is None or theirs == mine:
                continue
            ok = order.index(theirs) < order.index(mine) if allowed is None else theirs in allowed
            if not ok:
                bad.append(f"{m} ({mine}) imports {d} ({theirs})")
    return sorted(bad)


def test_every_room_imports_only_what_docs_design_allows():
    bad = layout_violations(ROOT)
    assert bad == [], "imports that docs/design.md's layout does not allow:\n" + "\n".join(bad)


def test_the_layout_check_finds_a_room_that_imports_what_it_may_not(tmp_path):
    import shutil

    shutil.copytree(ROOT / PKG, tmp_path / PKG, ignore=shutil.ignore_patterns("__pycache__", "conf"))
    (tmp_path / "docs").mkdir()
    shutil.copy(ROOT / "docs" / "design.md", tmp_path / "docs" / "design.md")
    assert layout_violations(tmp_path) == []
    skel = tmp_path / PKG / "skeleton.py"
    skel.write_text(skel.read_text() + "\n\ndef _late():\n    from violin_lightning import render  # noqa\n")
    assert layout_violations(tmp_path) == ["violin_lightning.skeleton (skeleton.py) imports "
                                           "violin_lightning.render (render.py)"]


# ------------------------------------------------------------------ sizes


def _function_lengths(root: Path) -> list[tuple[int, str]]:
    """``(end_lineno - lineno + 1, where)`` of every function and method under ``root/violin_lightning``."""
    out = []
    for path in modules(root).values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out.append((node.end_lineno - node.lineno + 1, f"{path.relative_to(root)}:{node.lineno} {node.name}"))
    return out


def test_at_most_five_functions_over_sixty_lines():
    long = sorted((n, w) for n, w in _function_lengths(ROOT) if n > 60)
    assert len(long) <= 5, long


def test_m_s_lightning_module_only_orchestrates():
    path = ROOT / PKG / "models" / "motion" / "module.py"
    tree = ast.parse(path.read_text())
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "MotionDiffusionModule"]
    methods = [f for f in cls.body if isinstance(f, ast.FunctionDef)]
    assert len(path.read_text().splitlines()) <= 350 and len(methods) <= 25, (len(methods),)
