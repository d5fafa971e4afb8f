"""The package's import graph has no cycle, counting imports inside functions as well.

Every `import dcbrl...` / `from dcbrl... import ...` in every module of src/dcbrl (at any depth
of the syntax tree) is an edge; a cycle means two modules that cannot be read (or imported)
one without the other. Also: building the CLI's parser imports neither numba nor the studies.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import dcbrl

ROOT = Path(dcbrl.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(name: str, modules: set[str]) -> str | None:
    """The longest prefix of `name` that is a module of the package (a `from m import f`)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """module -> the package's modules it imports (module level and inside functions)."""
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    modules = set(files)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                targets = [f"{base}.{a.name}" for a in node.names] + [base]
            for t in targets:
                if t.startswith("dcbrl") and (hit := _resolve(t, modules)) and hit != mod:
                    graph[mod].add(hit)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a path [a, b, ..., a], or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return [*stack[stack.index(n):], n]
            if n not in state and (cycle := visit(n)):
                return cycle
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            return cycle
    return None


def test_finds_a_cycle_when_there_is_one() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_graph_sees_function_level_imports() -> None:
    graph = import_graph()
    assert "dcbrl.experiments.runner" in graph["dcbrl.cli"]  # imported inside cmd_run
    assert "dcbrl.experiments.studies.channel" in graph["dcbrl.cli"]


def test_no_import_cycle_in_the_package() -> None:
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle or [])


#: The package's layers, lowest first: a module imports from its own layer or lower ones only
#: (DESIGN.md). The package root only registers the environments by name.
LAYERS = (
    ("dcbrl", "dcbrl._jit", "dcbrl.arrays", "dcbrl.errors", "dcbrl.limits", "dcbrl.streams"),
    ("dcbrl.comms",),
    ("dcbrl.envs",),
    ("dcbrl.cbr",),
    ("dcbrl.learners",),
    ("dcbrl.integration",),
    ("dcbrl.experiments", "dcbrl.results"),
    ("dcbrl.cli",),
)


def layer(module: str) -> int:
    """The index in `LAYERS` of the longest prefix naming `module`'s layer."""
    best, found = -1, -1
    for i, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and len(name) > best:
                best, found = len(name), i
    assert found >= 0, f"{module}: in no layer"
    return found


def test_imports_point_down_the_layers() -> None:
    """envs do not import learners, cbr does not import learners, nothing imports the command
    line: each layer builds on the ones below it only."""
    upward = sorted(f"{m} -> {n}" for m, targets in import_graph().items() for n in targets
                    if layer(n) > layer(m))
    assert upward == []
    assert layer("dcbrl.envs.world") < layer("dcbrl.learners.base")


def test_building_the_parser_imports_no_kernel_or_study() -> None:
    code = ("import sys; from dcbrl.cli import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m.startswith(('numba', 'numpy', "
            "'matplotlib', 'dcbrl.experiments'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"


def printed(code: str) -> list[str]:
    """The lines `code` prints in a fresh interpreter (its imports are its own)."""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    return done.stdout.splitlines()


def test_the_training_loop_imports_neither_pettingzoo_nor_gymnasium() -> None:
    """The batched core and the loop do without the façades (0.2 s of imports); a façade's
    name still reaches them, and PettingZoo's registry still holds dcbrl's environments."""
    code = (
        "import sys\n"
        "import dcbrl.experiments.loop, dcbrl.experiments.runner, dcbrl.envs.rover\n"
        "print(sorted(m for m in ('pettingzoo', 'gymnasium') if m in sys.modules))\n"
        "from dcbrl.envs import GridWorldParallelEnv\n"
        "from dcbrl.envs.rover import RoverParallelEnv, register_rover\n"
        "import pettingzoo\n"
        "print(GridWorldParallelEnv.__module__, RoverParallelEnv.__module__, "
        "'dcbrl/GridWorld-v0' in pettingzoo.parallel_registry, "
        "'dcbrl/Rover-v0' in pettingzoo.parallel_registry)\n"
        "import dcbrl.envs\n"
        "try:\n    dcbrl.envs.NoSuchName\nexcept AttributeError as e:\n    print(e)\n"
    )
    out = printed(code)
    assert out[0] == "[]"
    assert out[1].split() == ["dcbrl.envs.pettingzoo_env", "dcbrl.envs.rover.pettingzoo_env",
                              "True", "True"]
    assert out[2] == "module 'dcbrl.envs' has no attribute 'NoSuchName'"


def test_the_report_imports_no_kernel() -> None:
    """The report's modules (the command line's report helper imports them beside the training)
    reach the learners' labels and the faults' tables, not numba or a kernel module; the
    learners' package still gives its teams and base names on first use."""
    code = (
        "import sys\n"
        "import dcbrl.experiments.report, dcbrl.experiments.plots, dcbrl.learners\n"
        "print(sorted(m for m in sys.modules if m.startswith('numba') or m in "
        "('dcbrl._jit', 'dcbrl.learners.base', 'dcbrl.learners.team', 'dcbrl.cbr.case_base')))\n"
        "from dcbrl.learners import CLASSES, KeySpace, Learner, Outgoing, make_learner\n"
        "print(sorted(CLASSES), KeySpace.__module__, Learner.__module__, Outgoing.__module__)\n"
        "try:\n    dcbrl.learners.NoSuchName\nexcept AttributeError as e:\n    print(e)\n"
    )
    out = printed(code)
    assert out[0] == "[]"
    assert out[1].split() == ["['dcbrl',", "'ma-hql',", "'ma-lql',", "'ma-ql']",
                              "dcbrl.envs.keys", "dcbrl.learners.base", "dcbrl.learners.base"]
    assert out[2] == "module 'dcbrl.learners' has no attribute 'NoSuchName'"
