"""The library's dependency rules, checked on its source with ``ast`` (nothing is imported).

* What a scheme, a condition or a component is written against (``robustgame.schemes``,
  ``robustgame.conditions``, the component packages, ``scoring``, ``options``, ``context``, and
  the ``results`` and ``configuration`` packages) never imports the driver or its front ends
  (``runner``, ``analysis``, ``sweeps``, ``cli``): not at the top, not lazily inside a function,
  not under ``TYPE_CHECKING``.
* The packages ``configuration, results, runner, analysis, sweeps, cli, schemes, conditions``
  import one another without a cycle.
* The driver names no built-in scheme or condition: it learns them from the registry and the
  configuration, so a plugin's is treated as a built-in one is (docstrings may name them).
* No docstring or comment points at documents outside the repository ("SPEC", "research/");
  they cite the repository's own design document (design §n).
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "robustgame"

#: Packages (and modules) whose code a scheme, condition or component is built on.
LOWER = ("robustgame.schemes", "robustgame.conditions", "robustgame.datasets", "robustgame.forecasters",
         "robustgame.adversaries", "robustgame.controllers", "robustgame.solvers", "robustgame.priors",
         "robustgame.nn", "robustgame.envs", "robustgame.scoring", "robustgame.options", "robustgame.context",
         "robustgame.results", "robustgame.configuration")
#: The driver's front ends, which nothing in LOWER may import.
UPPER = ("robustgame.runner", "robustgame.analysis", "robustgame.sweeps", "robustgame.cli")
#: The packages that must import one another without a cycle.
PACKAGES = ("configuration", "results", "runner", "analysis", "sweeps", "cli", "schemes", "conditions")
#: The driver: it must not know any scheme or condition by name.
DRIVER = ("robustgame.runner", "robustgame.configuration", "robustgame.results", "robustgame.sweeps",
          "robustgame.analysis", "robustgame.cli")
BUILT_IN_SCHEMES = {"original", "data_added", "random", "robust", "robust_pgd", "robust_pgd_added", "oracle"}
BUILT_IN_CONDITIONS = {"original", "ood", "real", "adversarial", "attack", "closed_loop", "closed_loop_ood"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES: dict[str, Path] = {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}
TREES: dict[str, ast.Module] = {m: ast.parse(p.read_text(encoding="utf-8"), filename=str(p)) for m, p in MODULES.items()}


def _within(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _resolve(module: str, node: ast.ImportFrom) -> str:
    """The absolute module of ``from ... import`` in ``module`` (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    package = module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]
    base = package.split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str) -> list[tuple[int, str]]:
    """``(line, imported module)`` for every import anywhere in ``module`` (top level, inside
    functions, under ``TYPE_CHECKING``), and ``importlib.import_module("...")``/``__import__``
    with a literal name; ``from pkg import name`` counts as importing ``pkg.name`` where that is
    a module."""
    out = []
    for node in ast.walk(TREES[module]):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            out.append((node.lineno, target))
            out += [(node.lineno, f"{target}.{a.name}") for a in node.names if f"{target}.{a.name}" in MODULES]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else ""
            if name in ("import_module", "__import__"):
                out.append((node.lineno, node.args[0].value))
    return [(line, m) for line, m in out if m == "robustgame" or m.startswith("robustgame.")]


def test_the_module_table_is_the_whole_package():
    # the checks below see every module: the packages they name exist and hold modules
    for prefix in (*LOWER, *UPPER, *DRIVER, *(f"robustgame.{p}" for p in PACKAGES)):
        assert any(_within(m, [prefix]) for m in MODULES), f"no module {prefix} under {ROOT}"
    assert {"robustgame.runner.experiment", "robustgame.schemes.games", "robustgame.conditions.base",
            "robustgame.cli"} <= set(MODULES)


def test_imports_of_sees_lazy_and_type_checking_imports():
    # the helper itself, on code that hides its imports as a module may
    src = ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from robustgame.runner import x\n"
           "def f():\n    import robustgame.sweeps.plan\n    from ..cli import main\n"
           "    importlib.import_module('robustgame.analysis')\n")
    TREES["robustgame.schemes._probe"] = ast.parse(src)
    MODULES["robustgame.schemes._probe"] = ROOT / "schemes" / "_probe.py"
    try:
        found = {m for _, m in imports_of("robustgame.schemes._probe")}
    finally:
        del TREES["robustgame.schemes._probe"], MODULES["robustgame.schemes._probe"]
    assert {"robustgame.runner", "robustgame.sweeps.plan", "robustgame.cli", "robustgame.analysis"} <= found


def test_schemes_conditions_and_components_never_import_the_driver():
    bad = [f"{MODULES[m].relative_to(ROOT.parent)}:{line} imports {target}"
           for m in MODULES if _within(m, LOWER)
           for line, target in imports_of(m) if _within(target, UPPER)]
    assert not bad, "imports from the driver where none may be:\n" + "\n".join(bad)


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in PACKAGES else None


def package_graph() -> dict[str, dict[str, list[str]]]:
    """``package -> {imported package: [where]}`` over PACKAGES, from every import of every module."""
    graph: dict[str, dict[str, list[str]]] = {p: {} for p in PACKAGES}
    for m in MODULES:
        src = _package(m)
        if src is None:
            continue
        for line, target in imports_of(m):
            dst = _package(target)
            if dst is not None and dst != src:
                graph[src].setdefault(dst, []).append(f"{MODULES[m].relative_to(ROOT.parent)}:{line} ({target})")
    return graph


def find_cycle(graph: dict[str, dict[str, list[str]]]) -> list[str] | None:
    """A cycle ``[a, b, ..., a]`` of ``graph``, or ``None`` (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_find_cycle_finds_a_cycle():
    assert find_cycle({"a": {"b": []}, "b": {"c": []}, "c": {"a": []}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b": []}, "b": {}, "c": {"a": [], "b": []}}) is None


def test_the_packages_import_one_another_without_a_cycle():
    graph = package_graph()
    cycle = find_cycle(graph)
    if cycle:
        where = "\n".join(f"  {a} -> {b}: " + "; ".join(graph[a][b]) for a, b in zip(cycle, cycle[1:]))
        pytest.fail("import cycle between packages " + " -> ".join(cycle) + ":\n" + where)
    # the dependencies the design relies on are really there (so the graph is not empty by mistake)
    assert "schemes" in graph["runner"] and "configuration" in graph["runner"] and "runner" in graph["cli"]


def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the docstring nodes (the first statement of a module, class or function, a string)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                out.add(id(first.value))
    return out


def _built_in_names() -> set[str]:
    """The built-in schemes' and conditions' names: those listed here and every one the library
    itself registers (so a new built-in is covered as soon as it exists)."""
    from robustgame.registry import REGISTRY

    registered = {n for kind in ("scheme", "condition") for n in REGISTRY.available(kind)
                  if REGISTRY.spec(kind, n).source.startswith("robustgame.")}
    return BUILT_IN_SCHEMES | BUILT_IN_CONDITIONS | registered


#: The one place a built-in name may appear in the driver, with why: ``real`` is also the name of
#: a fixed section of the configuration (``ExperimentConfig.real``: a component, the dataset of
#: real series), which the configuration's schema and the driver's data loading must name. Only
#: these modules, only this literal.
SECTION_NAMED_LIKE_A_CONDITION = {
    ("robustgame.configuration.schema", "real"): "COMPONENT_SECTIONS: the `real:` component section's kind",
    ("robustgame.configuration.derived", "real"): "DERIVED_ARGS: what the driver sets in the `real:` section",
    ("robustgame.runner.build", "real"): "load_data: injects the derived arguments of the `real:` section",
}


def test_the_driver_names_no_scheme_or_condition():
    names = _built_in_names()
    bad = []
    for m, tree in TREES.items():
        if not _within(m, DRIVER):
            continue
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names \
                    and id(node) not in docs and (m, node.value) not in SECTION_NAMED_LIKE_A_CONDITION:
                bad.append(f"{MODULES[m].relative_to(ROOT.parent)}:{node.lineno}: {node.value!r}")
    assert not bad, ("the driver names built-in schemes or conditions (derive them from the registry, the "
                     "configuration or the run's roles instead):\n" + "\n".join(bad))


def test_the_exceptions_are_the_fixed_section_and_still_needed():
    # each allowed literal is a field of ExperimentConfig (a driver section), and still occurs there
    from robustgame.configuration.schema import ExperimentConfig

    fields = set(ExperimentConfig.__dataclass_fields__)
    for (m, value) in SECTION_NAMED_LIKE_A_CONDITION:
        assert value in fields, value
        docs = _docstrings(TREES[m])
        assert any(isinstance(n, ast.Constant) and n.value == value and id(n) not in docs
                   for n in ast.walk(TREES[m])), f"{m} no longer names {value!r}: remove the exception"


_EXTERNAL = re.compile(r"\bSPEC\b|research/")


def test_no_docstring_or_comment_cites_an_external_spec():
    bad = []
    for m, tree in TREES.items():
        rel = MODULES[m].relative_to(ROOT.parent)
        for node in ast.walk(tree):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                doc = ast.get_docstring(node, clean=False)
                if doc and _EXTERNAL.search(doc):
                    line = getattr(node, "lineno", 1)
                    bad.append(f"{rel}:{line}: docstring: {_EXTERNAL.search(doc).group()!r}")
        for tok in tokenize.generate_tokens(io.StringIO(MODULES[m].read_text(encoding="utf-8")).readline):
            if tok.type == tokenize.COMMENT and _EXTERNAL.search(tok.string):
                bad.append(f"{rel}:{tok.start[0]}: comment: {tok.string.strip()}")
    assert not bad, "docstrings or comments cite documents outside the repository:\n" + "\n".join(bad)
