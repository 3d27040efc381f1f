"""The package layout's import direction: each package imports only from the layers below it, and no module imports
itself through others (a cycle). Imports inside functions count too: a lazy import is a dependency all the same.

The layers, lowest first (a package imports only from the layers below its own):

    helpers      constants, config_check, io, provenance, devices, release (and the package root, for __version__)
    outputs      the output rule (it writes its marker through io)
    geometry
    data
    model
    diffusion, evaluation, drawing, environment
    perception   (never training, pipeline or cli)
    pipeline
    training
    cli
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import monodiff9d

ROOT = Path(monodiff9d.__file__).resolve().parent

LAYERS: tuple[frozenset[str], ...] = (
    frozenset({"", "constants", "config_check", "io", "provenance", "devices", "release"}),
    frozenset({"outputs"}),
    frozenset({"geometry"}),
    frozenset({"data"}),
    frozenset({"model"}),
    frozenset({"diffusion", "evaluation", "drawing", "environment"}),
    frozenset({"perception"}),
    frozenset({"pipeline"}),
    frozenset({"export"}),  # ONNX graphs of the pipeline's networks; nothing below imports it
    frozenset({"training"}),
    frozenset({"cli"}),
)


def _modules() -> dict[str, Path]:
    mods = {}
    for f in ROOT.rglob("*.py"):
        parts = f.relative_to(ROOT).with_suffix("").parts
        name = ".".join(("monodiff9d", *parts)).removesuffix(".__init__")
        mods[name] = f
    return mods


def _imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the monodiff9d modules it imports (anywhere in its code), each resolved to a module file."""
    graph: dict[str, set[str]] = defaultdict(set)
    for mod, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in mods:  # 'pkg.mod.name' -> 'pkg.mod'
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph[mod].add(t)
    return graph


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _layer(package: str) -> int:
    for i, layer in enumerate(LAYERS):
        if package in layer:
            return i
    raise AssertionError(f"package {package!r} is in no layer of tests/test_layout.py: add it where it belongs")


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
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
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on_stack.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def _upward(graph: dict[str, set[str]]) -> list[str]:
    """The imports of ``graph`` against the layer order, as ``'importer -> imported'``."""
    wrong = []
    for mod, targets in graph.items():
        src = _package(mod)
        for t in targets:
            dst = _package(t)
            if dst == src:
                continue
            if _layer(dst) >= _layer(src):  # up, or sideways to another package of the same layer
                wrong.append(f"{mod} -> {t}")
    return sorted(wrong)


def test_every_import_goes_down_the_layers():
    wrong = _upward(_imports(_modules()))
    assert not wrong, "imports against the layer order:\n" + "\n".join(wrong)


def test_no_module_imports_itself_through_others():
    assert _cycles(_imports(_modules())) == []


def test_the_checks_see_a_planted_cycle_and_upward_imports():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    planted = {
        "monodiff9d.perception.depth.trained": {"monodiff9d.training.interrupt", "monodiff9d.data.codecs"},
        "monodiff9d.io": {"monodiff9d.constants"},
        "monodiff9d.evaluation.metrics": {"monodiff9d.diffusion.loss", "monodiff9d.geometry.boxes"},
    }
    assert _upward(planted) == [  # up, and two sideways
        "monodiff9d.evaluation.metrics -> monodiff9d.diffusion.loss",
        "monodiff9d.io -> monodiff9d.constants",
        "monodiff9d.perception.depth.trained -> monodiff9d.training.interrupt",
    ]
    # the real graph is read: the pipeline's imports are found, lazy ones included
    pipeline = _imports(_modules())["monodiff9d.pipeline"]
    assert {"monodiff9d.perception.registry", "monodiff9d.diffusion.sampling"} <= pipeline


def test_no_training_code_under_perception():
    offenders = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "perception").rglob("*.py")
        if "training" in p.name or "fit(" in p.read_text() or "optimizer.step" in p.read_text()
    ]
    assert offenders == []
