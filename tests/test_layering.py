"""The package's layers: which modules may import which. The algorithm sits at the bottom; data, experts and envs
beside it; the zoo and the command line on top; the benchmark harness outside the package."""

import ast
import json
import subprocess
import sys
from pathlib import Path
from typing import Dict, Iterator, List, Set, Tuple

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_forger"

ALGORITHM = ("sb3_forger.forger", "sb3_forger.dqn", "sb3_forger.qrdqn")
# what importing an algorithm module must never load (also checked in a fresh interpreter)
NOT_UNDER_THE_ALGORITHM = (
    "sb3_forger.datasets",
    "sb3_forger.experts",
    "sb3_forger.envs",
    "sb3_forger.hierarchy",
    "sb3_forger.zoo",
    "harness",
    "crafter",
    "imitation",
    "rl_zoo3",
    "minari",
)


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, top_level_only: bool = False) -> Iterator[str]:
    """Every module a file imports (inside functions too, unless ``top_level_only``), as absolute names."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else ast.walk(tree)
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    for node in nodes:
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                yield ".".join(base + ([node.module] if node.module else []))
            else:
                assert node.module is not None
                yield node.module
                # `from sb3_forger.x import y` may import the submodule sb3_forger.x.y
                yield from (f"{node.module}.{alias.name}" for alias in node.names)


def modules() -> Dict[str, Path]:
    return {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def starts(name: str, prefixes: Tuple[str, ...]) -> bool:
    return any(name == prefix or name.startswith(prefix + ".") for prefix in prefixes)


def violations(
    sources: Tuple[str, ...], forbidden: Tuple[str, ...], allowed: Tuple[str, ...] = (), exact: bool = False
) -> List[str]:
    """The imports from modules in ``sources`` (packages and their submodules, or exactly those names) to ``forbidden``."""
    found = []
    for name, path in modules().items():
        if (name in sources) if exact else starts(name, sources):
            found += [f"{name} -> {imported}" for imported in imports_of(path) if starts(imported, forbidden)]
            found = [item for item in found if not starts(item.split(" -> ")[1], allowed)]
    return found


def test_the_algorithm_imports_no_data_expert_env_hierarchy_or_benchmark_code():
    assert violations(ALGORITHM, NOT_UNDER_THE_ALGORITHM) == []


def test_demonstrations_import_only_common():
    internal = [
        item
        for item in violations(("sb3_forger.demonstrations",), ("sb3_forger",))
        if not starts(item.split(" -> ")[1], ("sb3_forger.common", "sb3_forger.demonstrations"))
    ]
    assert internal == []


def test_generic_hierarchy_modules_know_nothing_of_crafter():
    generic = tuple(name for name in modules() if starts(name, ("sb3_forger.hierarchy",)) and not name.endswith(".crafter"))
    crafter = ("sb3_forger.envs.crafter", "sb3_forger.experts.crafter", "sb3_forger.hierarchy.crafter", "crafter")
    assert violations(generic, crafter, exact=True) == []


def test_experts_do_not_import_datasets_and_nothing_imports_the_benchmark():
    assert violations(("sb3_forger.experts",), ("sb3_forger.datasets",)) == []
    assert violations(("sb3_forger",), ("harness", "benchmarks")) == []


def test_no_import_cycles_between_modules():
    graph: Dict[str, Set[str]] = {}
    names = modules()
    for name, path in names.items():
        graph[name] = {
            imported for imported in imports_of(path, top_level_only=True) if imported in names and imported != name
        }

    # a package imports its submodules (re-exports) and they import their package's __init__ implicitly: cycles
    # through a package's own __init__ are how Python packages work; every other cycle is a design error
    def parent_edge(src: str, dst: str) -> bool:
        return src.startswith(dst + ".") or dst.startswith(src + ".")

    state: Dict[str, int] = {}
    cycles: List[List[str]] = []

    def visit(node: str, stack: List[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if parent_edge(node, nxt):
                continue
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert cycles == []


@pytest.mark.parametrize(
    "module", ["sb3_forger", "sb3_forger.forger", "sb3_forger.dqn", "sb3_forger.qrdqn", "sb3_forger.demonstrations"]
)
def test_importing_a_learner_loads_none_of_the_layers_above(module):
    script = f"import json, sys\nimport {module}\nprint(json.dumps(sorted(sys.modules)))"
    loaded = json.loads(subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout)
    assert [name for name in loaded if starts(name, NOT_UNDER_THE_ALGORITHM)] == []


def test_the_hierarchy_is_still_a_top_level_name():
    script = "import sb3_forger\nfrom sb3_forger import HierarchicalForgER\nprint(HierarchicalForgER.__module__)"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "sb3_forger.hierarchy.hierarchical_forger"
