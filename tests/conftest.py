import os

import pytest
import torch as th

# tiny networks: one intra-op thread is much faster than two contending ones on a 2-core machine
th.set_num_threads(1)
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


@pytest.fixture
def tmp_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path
