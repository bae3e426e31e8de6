"""Import the scripts of ``benchmarks/`` in tests (the folder is not a package)."""

import importlib.util
from pathlib import Path
from types import ModuleType

BENCHMARKS_DIR = Path(__file__).resolve().parents[1] / "benchmarks"


def benchmark_script_path(name: str) -> Path:
    """The path of ``benchmarks/<name>.py``."""
    return BENCHMARKS_DIR / f"{name}.py"


def load_benchmark_script(name: str) -> ModuleType:
    """``benchmarks/<name>.py`` imported as a module (its ``main`` is not run)."""
    spec = importlib.util.spec_from_file_location(f"benchmark_script_{name}", benchmark_script_path(name))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
