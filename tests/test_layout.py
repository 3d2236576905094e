"""The house's rules, checked on the source: no import circle between the project's modules
(function-local imports included), no function over 60 lines in the library and the tuner's
programs, every file over 300 lines named in docs/DESIGN.md with the reason it is one idea."""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOPS = ("dcaljax", "tune", "benchmarks")


def _modules() -> dict:
    out = {}
    for top in TOPS:
        for dp, _, fs in os.walk(os.path.join(ROOT, top)):
            for f in fs:
                if f.endswith(".py"):
                    m = os.path.relpath(os.path.join(dp, f), ROOT)[:-3].replace(os.sep, ".")
                    out[m.removesuffix(".__init__")] = os.path.join(dp, f)
    return out


def imports(mods: dict) -> dict:
    """module -> the project modules it imports anywhere in its text (a package's imports of its
    own submodules, re-exports, and the lazy top-level namespace left out)."""
    edges = {}
    for m, p in mods.items():
        pkg = m if p.endswith("__init__.py") else m.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(open(p).read())):
            if isinstance(node, ast.ImportFrom):
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1] if node.level else []
                mod = ".".join(base + ([node.module] if node.module else []))
                found |= {f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod for a in node.names}
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
        own = m + "." if p.endswith("__init__.py") else None
        edges[m] = {t for t in found if t in mods and t != m and not (own and t.startswith(own))}
    edges["dcaljax"] = set()
    return edges


def cycles(edges: dict) -> list:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
                on.discard(comp[-1])
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return out


def test_no_import_circle():
    assert cycles(imports(_modules())) == []


def test_the_circle_finder_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_function_over_60_lines_in_the_library_and_the_tuner():
    long = []
    for m, p in _modules().items():
        if m.startswith(("dcaljax", "tune")):
            for node in ast.walk(ast.parse(open(p).read())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60:
                    long.append(f"{m}.{node.name}: {node.end_lineno - node.lineno + 1} lines")
    assert long == []


def test_every_file_over_300_lines_is_named_in_design():
    design = open(os.path.join(ROOT, "docs", "DESIGN.md")).read()
    big = [
        os.path.relpath(p, ROOT)
        for p in _modules().values()
        if open(p).read().count("\n") > 300 and os.path.relpath(p, ROOT) not in design
    ]
    assert big == []
