import os
import sys
from pathlib import Path

import pytest
import torch as th

# tiny networks: one intra-op thread is much faster than two contending ones on a 2-core machine
th.set_num_threads(1)
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
# the benchmark harness lives outside the package, next to the scripts that import it
# (and the interpreters some tests start find it too)
HARNESS_ROOT = str(Path(__file__).resolve().parents[1] / "benchmarks")
sys.path.insert(0, HARNESS_ROOT)
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [HARNESS_ROOT, os.environ.get("PYTHONPATH")]))


@pytest.fixture
def tmp_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path
