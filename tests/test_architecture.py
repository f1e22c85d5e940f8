"""The data flows one way: read from the source text (lazy, function-level imports included),
no module imports a module of a higher layer and there is no import cycle; no file is over
~500 lines and no function over ~80 without a reason stated at its top."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

PKG = Path(__file__).resolve().parent.parent / "dwqc_cli"

# lowest first; modules of one layer may import each other (within a subpackage) but never
# a higher layer. config (pure scenario models) sits below plant, which reads them.
LAYERS = [
    {"errors", "io", "_version", "sources"},
    {"config"},
    {"plant"},
    {"solver"},
    {"hydraulics"},
    {"partition"},
    {"identify"},
    {"planning"},
    {"control"},
    {"simulate"},
    {"results"},
    {"pipeline"},
    {"batch", "scenario_gen"},
    {"operation"},
    {"api", "gym"},
    {"cli", "__main__", ""},
]
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}
MAX_FILE_LINES = 520
MAX_FUNCTION_LINES = 80
REASON = "long because"      # a long function says why in its docstring


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        rel = p.relative_to(PKG.parent).with_suffix("")
        name = ".".join(rel.parts)
        if name.endswith(".__init__"):
            name = name[: -len(".__init__")]
        out[name] = p
    return out


def _imports(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        targets = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        for t in targets:
            while t and t not in mods and "." in t:
                t = t.rsplit(".", 1)[0]
            if t in mods and t != name:
                out.add(t)
    return out


def _sub(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else ""


def _graph():
    mods = _modules()
    return mods, {m: _imports(m, p, mods) for m, p in mods.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (as a path), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                got = visit(w)
                if got:
                    return got
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state:
            got = visit(v)
            if got:
                return got
    return None


def test_every_subpackage_has_a_layer():
    mods, _ = _graph()
    assert {_sub(m) for m in mods} <= set(LAYER), "add the new subpackage to LAYERS"


def test_no_module_imports_a_higher_layer():
    mods, graph = _graph()
    bad = [f"{m} -> {t}" for m, ts in graph.items() for t in ts
           if LAYER[_sub(t)] > LAYER[_sub(m)] and _sub(m) != ""]
    assert not bad, "lower layer imports a higher one:\n" + "\n".join(sorted(bad))


def test_no_import_cycle_between_modules_or_subpackages():
    _, graph = _graph()
    # the package root only re-exports the API lazily (``dwqc_cli.run``): not part of the flow
    mod_graph = {m: {t for t in ts if t != "dwqc_cli"} for m, ts in graph.items() if m != "dwqc_cli"}
    assert _cycle(mod_graph) is None, f"module import cycle: {' -> '.join(_cycle(mod_graph))}"
    subs: dict[str, set[str]] = defaultdict(set)
    for m, ts in mod_graph.items():
        subs[_sub(m)] |= {_sub(t) for t in ts if _sub(t) != _sub(m)}
    assert _cycle(subs) is None, f"subpackage import cycle: {' -> '.join(_cycle(subs))}"


def test_the_checker_finds_a_lazy_cycle(tmp_path):
    a = {"p.a": {"p.b"}, "p.b": {"p.a"}}     # what a function-level import back would give
    assert _cycle(a) == ["p.a", "p.b", "p.a"]


def test_files_and_functions_stay_small_or_say_why():
    long_files, long_funcs = [], []
    for p in PKG.rglob("*.py"):
        text = p.read_text(encoding="utf-8")
        n = text.count("\n")
        head = " ".join(text.split('"""')[1].split()).lower() if text.startswith('"""') else ""
        if n > MAX_FILE_LINES and REASON not in head:
            long_files.append(f"{p.relative_to(PKG)} ({n} lines)")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                doc = " ".join((ast.get_docstring(node) or "").split()).lower()
                if length > MAX_FUNCTION_LINES and REASON not in doc:
                    long_funcs.append(f"{p.relative_to(PKG)}:{node.lineno} {node.name} ({length} lines)")
    assert not long_files, "files over ~500 lines without a reason at the top: " + ", ".join(long_files)
    assert not long_funcs, "functions over 80 lines without a reason: " + ", ".join(long_funcs)
