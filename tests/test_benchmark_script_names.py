"""The scripts in ``benchmarks/`` run as ``python benchmarks/<name>.py``, which puts that folder first on ``sys.path``."""

import os
import sys
from importlib.machinery import PathFinder

import pytest
from benchmark_scripts import BENCHMARKS_DIR

SCRIPT_NAMES = sorted(path.stem for path in BENCHMARKS_DIR.glob("*.py"))


def test_the_folder_holds_the_scripts() -> None:
    assert {"run", "report", "crafter_hierarchy"} <= set(SCRIPT_NAMES)


@pytest.mark.parametrize("name", SCRIPT_NAMES)
def test_no_benchmark_script_shadows_an_importable_module(name: str) -> None:
    # A script named like a module (``crafter.py`` beside the ``crafter`` package) would be imported instead of it, by
    # every script of the folder and by the worker processes they start.
    elsewhere = [entry for entry in sys.path if os.path.abspath(entry or os.curdir) != str(BENCHMARKS_DIR)]
    spec = PathFinder.find_spec(name, elsewhere)
    assert (
        name not in sys.builtin_module_names and spec is None
    ), f"benchmarks/{name}.py has the name of an importable module ({spec.origin if spec else 'built in'}): rename it"
