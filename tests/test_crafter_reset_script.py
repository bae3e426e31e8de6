"""benchmarks/crafter_reset.py: the two variants really differ in whether numba is loaded."""

import importlib.util

import pytest
from benchmark_scripts import load_benchmark_script

pytest.importorskip("crafter")


@pytest.mark.slow
def test_the_variants_differ_only_in_numba():
    script = load_benchmark_script("crafter_reset")
    without = script.measure(1, numba=False)
    assert without["numba"] is False and len(without["seconds"]) == 1 and without["mean"] > 0
    with_numba = script.measure(1, numba=True)
    assert with_numba["numba"] is (importlib.util.find_spec("numba") is not None)
    # numba changes how fast the terrain is generated, not which terrain
    assert with_numba["worlds"] == without["worlds"]
