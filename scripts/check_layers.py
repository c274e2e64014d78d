"""The import contract of rnbf_cli, checked by `make lint`: no import cycle between modules, and
each layer imports only from its own layer and the ones below it. Function-local imports count
as much as module-level ones: deferring an import hides a cycle from Python, not from a reader.

    python scripts/check_layers.py [PACKAGE_DIR]     (default: rnbf_cli beside this folder)

Exits 1 with one line per violation.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

# Lowest first; a layer's modules may import from their own layer and any layer before it.
# The data flows up: readers -> dataset -> sdf -> fields -> export / eval -> control -> sim -> cli.
LAYERS = [
    ("version", "errors", "io", "thirdparty", "opencv", "allocator", "process", "plots", "presets", "output"),
    ("geometry",),
    ("config",),
    ("perception", "readers"),
    ("dataset",),
    ("render",),
    ("fixtures", "runfolder"),
    ("sdf",),
    ("fields",),
    ("baselines", "export", "sweep"),
    ("eval",),
    ("control",),
    ("viz",),
    ("training",),
    ("sim",),
    ("api",),
    ("cli",),
    ("__init__",),  # the package itself: the API's names
]
LEVEL = {name: k for k, names in enumerate(LAYERS) for name in names}


def modules(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package at `root`."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(path: Path, package: str, known: dict) -> list[tuple[int, str]]:
    """(line, module) for each first-party module that `path` imports, anywhere in the file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            while name.startswith(package) and name not in known:
                name = name.rpartition(".")[0]
            if name.startswith(package):
                found.append((node.lineno, name))
    return found


def layer(module: str) -> str:
    parts = module.split(".")
    return "__init__" if len(parts) == 1 else parts[1]


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iteratively)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = counter[0]
        counter[0] += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges[w]))))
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
                    found.append(sorted(comp))
    return found


def check(root: Path) -> list[str]:
    """Every violation of the contract, one line each."""
    known = modules(root)
    package = root.name
    edges: dict[str, set[str]] = defaultdict(set)
    problems = []
    for module, path in known.items():
        edges[module]
        for line, target in imports(path, package, known):
            if target == module:
                continue
            edges[module].add(target)
            a, b = layer(module), layer(target)
            if a not in LEVEL or b not in LEVEL:
                problems.append(f"{path}:{line}: layer '{a if a not in LEVEL else b}' is not in LAYERS")
            elif LEVEL[b] > LEVEL[a]:
                problems.append(f"{path}:{line}: {module} ({a}) imports {target} ({b}), a layer above it")
    problems += [f"import cycle: {' -> '.join(c)}" for c in cycles(edges)]
    return problems


def main() -> int:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "rnbf_cli"
    problems = check(root)
    for p in problems:
        print(p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
