"""The package's layers, read from its own import statements (issue 38): no import circle, policies
below the tools that use them, the trainer imported only by what trains.

Every ``import`` counts, at module level or inside a function, under ``TYPE_CHECKING`` or not: a
function-level import that runs the wrong way is still a dependency the wrong way."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted((SRC / "anyview").rglob("*.py")):
        parts = list(p.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The anyview module ``name`` lives in (the longest prefix that is one), else None."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> list[tuple[str, str]]:
    """(imported anyview module, imported name or '') for every import statement of ``module``."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(m, "") for a in node.names if (m := _resolve(a.name))]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for a in node.names:
                sub = _resolve(f"{source}.{a.name}")
                if sub and sub != source and sub in MODULES:  # `from pkg import module`
                    out.append((sub, ""))
                elif m := _resolve(source):
                    out.append((m, a.name))
    return [(m, n) for m, n in out if m != module]


GRAPH = {m: sorted({dep for dep, _ in _imports(m)}) for m in MODULES}


def _cycles(graph: dict[str, list[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, comps, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(graph[w])))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    comps.append(sorted(comp))
    return comps


def test_the_checker_sees_a_circle():
    # The checker itself, on a made-up graph: a -> b -> c -> a is one circle, d alone is none.
    assert _cycles({"a": ["b"], "b": ["c"], "c": ["a", "d"], "d": []}) == [["a", "b", "c"]]
    assert _cycles({"a": ["b"], "b": []}) == []
    # ... and on the real package it resolves relative and `from pkg import module` imports.
    assert "anyview.geometry" in GRAPH["anyview.nn.pose"]
    assert "anyview.policies.dp.modeling" in GRAPH["anyview.policies.pm_dp.modeling"]


def test_no_import_circle():
    assert _cycles(GRAPH) == []


ABOVE_POLICIES = ("anyview.evaluation", "anyview.serve", "anyview.benchmark", "anyview.train", "anyview.cli", "anyview.demo")


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


@pytest.mark.parametrize("module", [m for m in MODULES if _under(m, "anyview.policies")])
def test_policies_do_not_import_the_tools_above_them(module):
    up = [dep for dep in GRAPH[module] if any(_under(dep, p) for p in ABOVE_POLICIES)]
    assert up == [], f"{module} imports {up}"


def _policy_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if len(parts) > 3 and parts[1] == "policies" else None


def test_no_policy_imports_another_policys_private_names():
    bad = [
        (m, dep, name)
        for m in MODULES
        if _policy_of(m)
        for dep, name in _imports(m)
        if _policy_of(dep) not in (None, _policy_of(m)) and name.startswith("_")
    ]
    assert bad == []


def test_only_what_trains_imports_the_trainer():
    allowed = {"anyview.cli", "anyview.demo"} | {m for m in MODULES if _under(m, "anyview.benchmark") or _under(m, "anyview.train")}
    users = sorted(m for m in MODULES if any(_under(dep, "anyview.train") for dep in GRAPH[m]) and m not in allowed)
    assert users == []
