"""The package's structure, read as a newcomer reads it.

- imports flow one way: no cycle, counting imports inside functions;
- an import inside a function is only for a heavy or optional dependency, and says why on its line;
- no module over 400 lines (the GPU kernel excepted: one kernel reads best whole) and no function
  over 80 lines;
- comments explain the code: no lab notebook (session numbers, dated runs, machine names) in it;
  figures and where they were measured belong in the README and docs/.
"""
from __future__ import annotations

import ast
import io
import os
import re
import tokenize

ROOT = os.path.join(os.path.dirname(__file__), "..", "cpgjax")


def _modules() -> dict[str, str]:
    mods = {}
    for folder, _, names in os.walk(ROOT):
        for n in names:
            if n.endswith(".py"):
                path = os.path.join(folder, n)
                mod = os.path.relpath(path, os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                mods[mod.removesuffix(".__init__")] = path
    return mods


def _imports(mod: str, path: str, mods: dict) -> set[str]:
    """Every cpgjax module ``mod`` imports, anywhere in the file, also by name through importlib (a
    submodule's import of its own parent package is Python's doing, not an edge)."""
    pkg = mod if path.endswith("__init__.py") else mod.rpartition(".")[0]
    names = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module
            names |= {base} | {f"{base}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in mods:
            names.add(node.value)  # a module imported by name (importlib), as cli.py loads its command modules
    out = set()
    for name in names:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        if name and name != mod and not mod.startswith(name + "."):
            out.add(name)
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    assert "cpgjax.basin.engine" in graph and graph["cpgjax.basin.engine"]  # the walk sees the package
    assert "cpgjax.hardware.cli" in graph["cpgjax.cli"]  # and the command modules cli.py loads by name
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_cycles():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80
LONG_MODULES_ALLOWED = {"cpgjax.basin.kernels"}  # the Pallas kernel and its precision forms, one file


def test_no_module_over_400_lines_and_no_function_over_80():
    long_modules, long_functions = [], []
    for mod, path in _modules().items():
        text = open(path).read()
        if text.count("\n") > MAX_MODULE_LINES and mod not in LONG_MODULES_ALLOWED:
            long_modules.append(f"{mod}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long_functions.append(f"{mod}.{node.name}: {n} lines")
    assert long_modules == [] and long_functions == []


def _comments(text: str) -> dict[int, str]:
    return {tok.start[0]: tok.string for tok in tokenize.generate_tokens(io.StringIO(text).readline)
            if tok.type == tokenize.COMMENT}


def _local_imports_without_reason(path: str) -> list[str]:
    text = open(path).read()
    comments = _comments(text)
    out = []
    seen = set()
    for fn in ast.walk(ast.parse(text)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and node.lineno not in seen:
                seen.add(node.lineno)
                reason = " ".join(comments.get(k, "") for k in range(node.lineno, node.end_lineno + 1))
                if len(reason.lstrip("# ").split()) < 3:  # a reason is words, not a bare noqa
                    out.append(f"{path}:{node.lineno}")
    return out


def test_imports_inside_functions_say_why():
    missing = [loc for path in _modules().values() for loc in _local_imports_without_reason(path)]
    assert missing == [], "an import inside a function needs a reason on its line (a heavy or optional dependency)"


def test_the_local_import_check_sees_a_bare_one(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def a():\n    import cv2\n\n\ndef b():\n    import cv2  # OpenCV only when a video is written\n")
    assert _local_imports_without_reason(str(f)) == [f"{f}:2"]


LAB_NOTEBOOK = re.compile(r"\bsession \d+|\b20\d\d-\d\d-\d\d\b|\b[HA]100\b|\bH200\b|\bthis VM\b|\b2-core\b", re.I)


def test_comments_and_docstrings_are_not_a_lab_notebook():
    found = []
    for path in _modules().values():
        text = open(path).read()
        docs = [ast.get_docstring(n) or "" for n in ast.walk(ast.parse(text))
                if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))]
        for chunk in list(_comments(text).values()) + docs:
            found += [f"{path}: {m.group(0)!r}" for m in LAB_NOTEBOOK.finditer(chunk)]
    assert found == []
