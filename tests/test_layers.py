"""The package's import graph: every import (lazy ones inside functions included) goes from a
higher layer to a lower one or stays inside its own package, and no module imports itself
back through a cycle. Read from the source with `ast`, so nothing is imported to check."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "vlash"

LAYERS: list[set[str]] = [
    {"cli_args"},  # the one command-line grammar (draccus), imports no vlash module
    {"core", "report"},  # the paper's ideas, pure numpy/torch; plain-text tables
    {"data"},  # offset datasets
    {"runtime"},  # engine, modes, clocks, workers and the interfaces they share
    {"policies"},  # chunk policies (vlash's own, LeRobot adapters)
    {"sim"},  # simulated robots and tasks, scripted experts, evaluation through the engine
    {"training"},  # the trainer, checkpoints, LoRA
    {"bench", "demo", "deploy", "serve", "evaluate"},  # commands
    {"cli"},
]
LAYER = {pkg: i for i, pkgs in enumerate(LAYERS) for pkg in pkgs}


def module_name(path: Path) -> str:
    rel = (
        path.relative_to(SRC.parent).with_suffix("")
        if path.is_relative_to(SRC)
        else Path("vlash", path.stem)
    )
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports(path: Path, modules: set[str]) -> set[str]:
    """Every vlash module `path` imports, at any depth of its code. `from pkg import sub`
    counts as importing the submodule `pkg.sub` when one exists, else `pkg`."""
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("vlash")}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            if not base.startswith("vlash"):
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.add(sub if sub in modules else base)
    return out


def graph() -> dict[str, set[str]]:
    files = {module_name(p): p for p in SRC.rglob("*.py")}
    names = set(files)
    return {m: {i for i in imports(p, names) if i in names and i != m} for m, p in files.items()}


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "vlash"


def test_every_package_has_a_layer():
    assert {package_of(m) for m in graph()} - {"vlash"} <= set(LAYER)


def test_no_import_from_a_lower_layer_to_a_higher_one():
    bad = []
    for m, deps in graph().items():
        src = package_of(m)
        for d in deps:
            dst = package_of(d)
            if src == dst or dst == "vlash":
                continue
            if src == "vlash" or LAYER[dst] >= LAYER[src]:
                bad.append(f"{m} -> {d}")
    assert not bad, "imports against the layering:\n" + "\n".join(sorted(bad))


def test_no_import_cycle():
    g = graph()
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(g[m]):
            if state.get(d) == 1:
                cycles.append(path[path.index(d) :] + [d] if d in path else [m, d])
            elif d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_checker_sees_lazy_imports(tmp_path):
    f = tmp_path / "mod.py"
    f.write_text("def f():\n    from vlash.training import lora\n    import vlash.core.flow\n")
    found = imports(f, {"vlash.training.lora", "vlash.core.flow"})
    assert found == {"vlash.training.lora", "vlash.core.flow"}
