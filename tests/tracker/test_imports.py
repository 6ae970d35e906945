"""The import graph of tracker/: no circles (imports inside functions and TYPE_CHECKING blocks
count too), one ``python -m`` mechanism (a thin shim per command, no ``__main__`` tail in any
other module), and no module over 500 lines."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
#: The public commands, ``python -m tracker.NAME``, each run by ``tracker.cli.NAME.main``.
COMMANDS = ("track", "evaluate", "fit", "train", "evaluate_matching")
MAX_LINES = 500


def module_files(root: Path, package: str) -> dict[str, Path]:
    """{dotted module name: file} of every module of ``package`` under ``root``."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """{module: the modules of ``package`` it imports}, from every import statement anywhere
    in the file (module level, inside functions, under ``if TYPE_CHECKING``). ``from a import
    b`` names module ``a.b`` when that is a module, else ``a``; relative imports resolved."""
    files = module_files(root, package)

    def known(name: str) -> str | None:
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in files.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found |= {known(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = here
                    for _ in range(node.level - 1):
                        anchor = anchor.rpartition(".")[0]
                    base = f"{anchor}.{base}" if base else anchor
                for alias in node.names:
                    full = f"{base}.{alias.name}"
                    found.add(full if full in files else known(base))
        graph[name] = {m for m in found if m is not None and m != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan): each holds at
    least one import circle; none means the graph is acyclic."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_checker_finds_a_circle_through_a_function_level_import(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from pkg.sub.b import thing\n")
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from pkg.sub import thing\n")
    (pkg / "sub" / "b.py").write_text("def thing():\n    from .. import a\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    graph = import_graph(tmp_path, "pkg")
    assert graph["pkg.sub.b"] == {"pkg.a"}        # "from .. import a": the module pkg.a
    assert graph["pkg.a"] == {"pkg.sub"} and graph["pkg.c"] == {"pkg.a"}
    assert cycles(graph) == [["pkg.a", "pkg.sub", "pkg.sub.b"]]
    (pkg / "sub" / "b.py").write_text("def thing():\n    pass\n")
    assert cycles(import_graph(tmp_path, "pkg")) == []


def test_tracker_has_no_import_circle():
    graph = import_graph(REPO, "tracker")
    assert len(graph) > 50                         # the whole package was read
    assert "tracker.config" in graph["tracker.tracking"]
    assert cycles(graph) == []


def test_each_command_is_a_thin_shim_and_no_other_module_has_a_main_tail():
    for name in COMMANDS:
        tree = ast.parse((REPO / "tracker" / f"{name}.py").read_text())
        body = tree.body
        assert isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
        imports = [ast.unparse(n) for n in body if isinstance(n, (ast.Import, ast.ImportFrom))]
        assert imports == ["import sys", f"from tracker.cli.{name} import main"], name
        tails = [n for n in body if isinstance(n, ast.If)]
        assert len(body) == 4 and len(tails) == 1
        assert ast.unparse(tails[0]) == "if __name__ == '__main__':\n    sys.exit(main())"
    shims = {REPO / "tracker" / f"{name}.py" for name in COMMANDS}
    with_tail = [p.relative_to(REPO).as_posix() for p in module_files(REPO, "tracker").values()
                 if p not in shims and "__main__" in p.read_text()]
    assert with_tail == []


@pytest.mark.parametrize("name", COMMANDS)
def test_python_m_runs_each_command(name):
    proc = subprocess.run([sys.executable, "-m", f"tracker.{name}", "--help"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f"python -m tracker.{name}" in proc.stdout


def test_every_tracker_module_is_at_most_500_lines():
    long = {p.relative_to(REPO).as_posix(): n for p in module_files(REPO, "tracker").values()
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}
