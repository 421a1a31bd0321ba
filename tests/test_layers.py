"""The layers hold: every import (module level or inside a function) points down the table
below, and no two modules import each other at module level. The table is what each
subpackage's ``__init__`` docstring says it may import."""

import ast
import subprocess
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (layer, what it may import besides itself); a module belongs to the longest layer prefix
MAY_IMPORT = {
    "planners.worlds": (),
    "planners": ("planners.worlds",),  # the shared modules
    "planners.exact": ("planners", "planners.worlds"),
    "planners.data": ("planners", "planners.worlds", "planners.exact"),
    "planners.search": ("planners", "planners.worlds", "planners.exact", "planners.data"),
    "planners.sampling": ("planners", "planners.worlds", "planners.exact", "planners.data"),
    "backdoor.spec": ("planners*",),
    "backdoor.triggers": ("planners*",),
    "backdoor.attack": ("planners*", "backdoor.spec", "backdoor.triggers"),
    "backdoor.defense": ("planners*", "backdoor.spec", "backdoor.triggers", "backdoor.attack",
                         "backdoor.experiments"),
    "backdoor.experiments": ("planners*", "backdoor.spec", "backdoor.triggers",
                             "backdoor.attack"),
    "sim": ("planners*", "backdoor*"),  # sim.argtypes and the package root
    "sim.simulator": ("planners*", "backdoor*", "sim"),
    "sim.pictures": ("planners*", "backdoor*", "sim"),
    "sim.episodes": ("planners*", "backdoor*", "sim", "sim.simulator", "sim.pictures"),
    "sim.bench": ("planners*", "backdoor*", "sim", "sim.simulator", "sim.pictures",
                  "sim.episodes"),
    "sim.defenses": ("planners*", "backdoor*", "sim", "sim.simulator", "sim.pictures",
                     "sim.episodes", "sim.bench"),
    "sim.cli": ("planners*", "backdoor*", "sim*"),
}
EXCEPTIONS = {
    # the front door loads the planners it names
    ("planners", "planners.exact"), ("planners", "planners.search"),
    ("planners", "planners.sampling"),
    # the python -m drivers of the subgoal head read their problems through the experiments
    ("backdoor.attack.astar_subgoals", "backdoor.experiments"),
}


def _modules() -> dict[str, Path]:
    files = subprocess.run(["git", "ls-files", "planners/*.py", "backdoor/*.py", "sim/*.py"],
                           capture_output=True, text=True, cwd=ROOT, check=True).stdout.split()
    return {f[:-3].replace("/", ".").removesuffix(".__init__"): ROOT / f for f in files}


def _imports(mods: dict[str, Path]) -> tuple[dict, dict]:
    """``(every import, module-level imports)``: module -> project modules it imports."""
    def owner(name):
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name

    every, top = defaultdict(set), defaultdict(set)
    for m, path in mods.items():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for n in names:
                t = owner(n)
                if t and t != m:
                    every[m].add(t)
                    if node in tree.body:
                        top[m].add(t)
    return every, top


def _layer(module: str) -> str:
    return max((k for k in MAY_IMPORT if module == k or module.startswith(k + ".")), key=len)


def _allowed(src: str, dst: str) -> bool:
    a, b = _layer(src), _layer(dst)
    if a == b or (src, b) in EXCEPTIONS or (a, b) in EXCEPTIONS:
        return True
    return any(b == p or (p.endswith("*") and (b == p[:-1] or b.startswith(p[:-1] + ".")))
               for p in MAY_IMPORT[a])


def test_every_import_points_down_the_layers():
    mods = _modules()
    every, _ = _imports(mods)
    upward = sorted(f"{m} -> {t}" for m, ts in every.items() for t in ts if not _allowed(m, t))
    assert not upward, "imports against the layer table:\n" + "\n".join(upward)


def test_no_two_modules_import_each_other_at_module_level():
    _, top = _imports(_modules())
    # a module reached again from itself along module-level imports is a circle
    seen, circles = {}, []

    def visit(m, stack):
        seen[m] = "open"
        for t in sorted(top.get(m, ())):
            if seen.get(t) == "open":
                circles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in seen:
                visit(t, stack + [t])
        seen[m] = "done"

    for m in sorted(top):
        if m not in seen:
            visit(m, [m])
    assert not circles, "module-level import circles:\n" + "\n".join(circles)


def test_the_checker_sees_an_upward_import():
    assert not _allowed("planners.worlds.maps", "backdoor.spec.language")
    assert not _allowed("sim.simulator.arena", "sim.episodes.closed_loop")
    assert _allowed("sim.episodes.demo", "sim.simulator.arena")
