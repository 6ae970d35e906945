"""Layering: the core never loads the workbench's stack, and loads heavy libraries only where
they are used (each case imports modules in a fresh interpreter and lists what got loaded); no
import circle between workbench modules or packages, and no path from the workbench through the
core back into it (every import statement of every module, read with ``ast``); each ``python -m
workbench.X`` entry is a shim that calls a ``cli`` module's ``main``."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CORE_MODULES = "[m.name for m in pkgutil.walk_packages(tracker.__path__, 'tracker.')]"
CASES = {
    # every module of the core: no viewer, no plotting, no simulator, no workbench
    "core": (f"import importlib, pkgutil, tracker; "
             f"[importlib.import_module(m) for m in {CORE_MODULES}]",
             ("rerun", "matplotlib", "open3d", "workbench")),
    # tracking and evaluating: no torch (the shipped learned model runs in numpy), and ortools
    # only to solve
    "tracking": ("import tracker.track, tracker.fit, tracker.cli.track, tracker.metrics, "
                 "tracker.model_io, tracker.costs.learned, tracker.nets, "
                 "tracker.cli.evaluate_matching", ("torch", "ortools", "rerun", "matplotlib")),
    # batch runs: Ray only inside the Ray executor, the replay and the report only in their
    # tasks (a batch of track + evaluate loads neither)
    "batch": ("import workbench.batch.cli, workbench.batch.run, workbench.batch.executors, "
              "workbench.batch.tasks",
              ("ray", "rerun", "matplotlib", "open3d", "torch")),
    # annotations, the review server and the report's tag summary: the standard library and
    # the core's file readers; the evaluation (scipy) only for `annotate auto`
    "annotate": ("import workbench.annotate.cli, workbench.review.app, workbench.review.cli, "
                 "workbench.annotate.summary, workbench.annotate.corrections",
                 ("rerun", "matplotlib", "open3d", "torch", "scipy", "ortools")),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_imports_stay_in_their_layer(case):
    imports, forbidden = CASES[case]
    code = f"import sys; {imports}; print(sorted(m for m in {forbidden!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rerun', 'open3d', 'torch', 'matplotlib'):
            raise ImportError(f'{name} is not a core dependency')
sys.meta_path.insert(0, Block())
"""


def test_tracking_works_with_only_the_core_dependencies(kitti_root, tmp_path):
    """The extras (rerun, open3d, torch, matplotlib) made unimportable: the tracker runs end to
    end with the default model, which is the shipped learned one (numpy backend), not the
    spatial fallback; then tracker.evaluate (python -m tracker.track, tracker.evaluate)."""
    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    code = BLOCKER + (
        "from tracker.cli import evaluate, track\n"
        f"assert track.main(['--data', {str(kitti_root)!r}, '--dets', {str(dets)!r}, "
        f"'--out', {str(tmp_path)!r}, '--seqs', '0017']) == 0\n"
        f"assert evaluate.main(['--data', {str(kitti_root)!r}, '--results', {str(tmp_path)!r}, "
        f"'--seqs', '0017']) == 0\n"
        "assert 'torch' not in sys.modules\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "0017.txt").stat().st_size > 0 and "TOTAL" in out.stdout
    model = json.loads((tmp_path / "config.json").read_text())["cost_model"]
    assert model["kind"] == "learned" and model["backend"] == "numpy", model
    assert model["source"].endswith("learned_car.npz")
    assert "spatial model" not in out.stderr            # no fallback note


@pytest.mark.slow
def test_tracking_imports_torch_only_for_training_or_appearance_models():
    """Both shipped models load without torch; training imports it."""
    code = ("import sys, tracker.track, tracker.model_io, tracker.cli.track, tracker.cli.train, "
            "tracker.cli.evaluate_matching; "
            "from tracker.classes import tracked_class; "
            "from tracker.model_io import load_model; "
            "load_model(tracked_class('Car').spatial_model_path); "
            "model, _ = load_model(tracked_class('Car').learned_model_path); "
            "assert model.backend == 'numpy'; "
            "print('torch' in sys.modules, end=' '); "
            "import tracker.learn.train; "
            "print('torch' in sys.modules, 'rerun' in sys.modules, 'workbench' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False True False False"


# ------------------------------------------------------------------------- the import graph
#: Import circles that exist today, each with what removes it. The list only shrinks: a new
#: circle fails, and so does an entry that is no longer a circle (delete it).
KNOWN_CYCLES = {
}


def module_files(root: Path = REPO, packages: tuple[str, ...] = ("tracker", "workbench")
                 ) -> dict[str, tuple[Path, bool]]:
    """Module name -> (its file, whether it is a package's ``__init__``)."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            modules[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return modules


def _parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def imported_modules(name: str, path: Path, is_package: bool, modules) -> set[str]:
    """The modules of ``modules`` that ``name`` imports: every import statement of its file
    (inside functions and ``if TYPE_CHECKING:`` too: a dependency either way), relative ones
    resolved, each to the module it names (``from a import b``: ``a.b`` when that is a module,
    else ``a``) and the packages above it, whose ``__init__`` runs first; not the importer's
    own packages (already being imported when it runs)."""
    package = name if is_package else name.rpartition(".")[0]
    named = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            named.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            named.add(base)
            named.update(f"{base}.{alias.name}" for alias in node.names)
    found = set()
    for target in named:
        parts = target.split(".")
        known = next((m for m in (".".join(parts[:i]) for i in range(len(parts), 0, -1))
                      if m in modules), None)
        if known is not None:
            found.update(m for m in [*_parents(known), known] if m in modules)
    return found - {name, *_parents(name)}


def import_graph(root: Path = REPO, packages: tuple[str, ...] = ("tracker", "workbench")
                 ) -> dict[str, set[str]]:
    modules = module_files(root, packages)
    return {name: imported_modules(name, path, is_package, modules)
            for name, (path, is_package) in modules.items()}


def cycles(graph: dict[str, set[str]]) -> set[frozenset[str]]:
    """The import circles: strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = set()

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.add(frozenset(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def package_graph(graph: dict[str, set[str]], top: str = "workbench") -> dict[str, set[str]]:
    """The graph between the parts of ``top`` (``workbench.replay``, ``workbench.cli`` ...): an
    edge where any module of one imports any module of another."""
    def part(name: str) -> str:
        return ".".join(name.split(".")[:2])

    parts: dict[str, set[str]] = {}
    for name, imported in graph.items():
        if name.startswith(f"{top}."):
            parts.setdefault(part(name), set()).update(
                part(m) for m in imported if m.startswith(f"{top}.") and part(m) != part(name))
    return parts


def test_the_graph_reads_every_kind_of_import(tmp_path):
    """On a hand-made package: relative imports, an import inside a function and under
    TYPE_CHECKING, ``from package import module``, the packages a module's import runs."""
    files = {
        "pkg/__init__.py": "from pkg.a import A\n",
        "pkg/a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import B\n"
                    "A = 1\n",
        "pkg/b.py": "import numpy\ndef f():\n    from pkg.sub import c\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/c.py": "from .. import a\nfrom . import d\n",
        "pkg/sub/d.py": "import pkg.sub.c as c\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    graph = import_graph(tmp_path, ("pkg",))
    assert graph == {"pkg": {"pkg.a"}, "pkg.a": {"pkg.b"}, "pkg.b": {"pkg.sub", "pkg.sub.c"},
                     "pkg.sub": set(), "pkg.sub.c": {"pkg.a", "pkg.sub.d"},
                     "pkg.sub.d": {"pkg.sub.c"}}
    assert cycles(graph) == {frozenset({"pkg.a", "pkg.b", "pkg.sub.c", "pkg.sub.d"})}
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == set()
    # Packages: two modules of one part import a module of the other, neither imports back.
    modules = {"workbench.a.x": {"workbench.b.y"}, "workbench.b.y": {"workbench.a.z"},
               "workbench.a.z": set(), "workbench.c": {"workbench.a.z"}}
    assert cycles(modules) == set()
    assert package_graph(modules) == {"workbench.a": {"workbench.b"},
                                      "workbench.b": {"workbench.a"}, "workbench.c":
                                      {"workbench.a"}}
    assert cycles(package_graph(modules)) == {frozenset({"workbench.a", "workbench.b"})}


def test_no_import_circle_in_the_workbench():
    """Between workbench modules, and between its packages (replay -> annotate -> replay is a
    circle even where no module imports itself back): none beyond :data:`KNOWN_CYCLES`."""
    graph = import_graph()
    found = {c for c in cycles(graph) | cycles(package_graph(graph))
             if any(m.split(".")[0] == "workbench" for m in c)}
    new = sorted(sorted(c) for c in found - set(KNOWN_CYCLES))
    assert not new, f"new import circle(s): {new}"
    gone = sorted(sorted(c) for c in set(KNOWN_CYCLES) - found)
    assert not gone, f"no longer a circle, delete it from KNOWN_CYCLES: {gone}"


def test_the_core_never_imports_the_workbench():
    """Not even inside a function: no path workbench -> tracker -> workbench."""
    graph = import_graph()
    back = {name: sorted(m for m in imported if m.split(".")[0] == "workbench")
            for name, imported in graph.items() if name.split(".")[0] == "tracker"}
    assert not {name: found for name, found in back.items() if found}


# --------------------------------------------------------------- python -m and command modules
#: Command code outside the one mechanism today, each with what removes it (only shrinks).
KNOWN_ENTRY_EXCEPTIONS: dict[str, str] = {}


def _is_cli_module(name: str) -> bool:
    parts = name.split(".")
    return "cli" in parts[1:]


def _shim_target(tree: ast.Module) -> str | None:
    """The module whose ``main`` a shim calls, or None when the file is more than a shim: a
    docstring, ``import sys``, ``from M import main`` and ``sys.exit(main())`` (under ``if
    __name__ == "__main__":`` where the file is a module, not a package's ``__main__.py``)."""
    body = [node for node in tree.body
            if not (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant))]
    if len(body) != 3:
        return None
    first, second, call = body
    if isinstance(call, ast.If) and ast.unparse(call.test) == "__name__ == '__main__'" \
            and len(call.body) == 1 and not call.orelse:
        call = call.body[0]
    shim = (ast.unparse(first) == "import sys" and isinstance(second, ast.ImportFrom)
            and [(a.name, a.asname) for a in second.names] == [("main", None)]
            and ast.unparse(call) == "sys.exit(main())")
    return second.module if shim else None


def _has_main_tail(tree: ast.Module) -> bool:
    return any(isinstance(node, ast.If) and ast.unparse(node.test) == "__name__ == '__main__'"
               for node in tree.body)


def test_every_python_m_entry_is_a_shim_that_calls_a_cli_module():
    """The one ``python -m`` mechanism: a package's ``__main__.py`` or a small module, each only
    calling ``main`` of a ``cli`` module (``workbench.X.cli``, ``workbench.X.cli.Y``); no other
    module of the workbench runs as ``__main__``; nothing beyond :data:`KNOWN_ENTRY_EXCEPTIONS`."""
    entries, problems = {}, {}
    for name, (path, _) in module_files(packages=("workbench",)).items():
        tree = ast.parse(path.read_text(), str(path))
        if path.name == "__main__.py" or _has_main_tail(tree):
            target = _shim_target(tree)
            if target is None:
                problems[name] = "runs as __main__ but is not a shim"
            elif not _is_cli_module(target):
                problems[name] = f"a shim to {target}, not a cli module"
            else:
                entries[name] = target
    new = {name: why for name, why in problems.items() if name not in KNOWN_ENTRY_EXCEPTIONS}
    assert not new, new
    gone = sorted(set(KNOWN_ENTRY_EXCEPTIONS) - set(problems))
    assert not gone, f"delete from KNOWN_ENTRY_EXCEPTIONS: {gone}"
    assert entries["workbench.batch.__main__"] == "workbench.batch.cli"
    assert entries["workbench.generate"] == "workbench.sim.cli.generate"


def test_argument_parsers_are_built_only_in_cli_modules():
    """Command-line code lives in ``cli`` modules; library modules never parse arguments."""
    outside = set()
    for name, (path, _) in module_files(packages=("workbench",)).items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call) and ast.unparse(node.func).endswith("ArgumentParser") \
                    and not _is_cli_module(name):
                outside.add(name)
    assert outside <= set(KNOWN_ENTRY_EXCEPTIONS), sorted(outside - set(KNOWN_ENTRY_EXCEPTIONS))
    assert "workbench.batch.cli" not in outside and "workbench.batch.run" not in outside
