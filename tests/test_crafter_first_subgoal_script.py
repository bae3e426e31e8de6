"""benchmarks/crafter_first_subgoal.py: the first subgoal model's imitating phase, measured in stages (smoke settings)."""

import json
import re

import numpy as np
import pytest
import torch as th
from benchmark_scripts import load_benchmark_script
from harness.crafter import SMOKE_SETTINGS


@pytest.fixture(scope="module")
def script():
    return load_benchmark_script("crafter_first_subgoal")


def test_measurements_per_checkpoint_agree_with_the_episode_counts(script, tmp_path):
    pytest.importorskip("crafter")
    out = tmp_path / "first_subgoal.json"
    threads = th.get_num_threads()
    try:
        argv = ["--smoke", "--checkpoints", "2", "5", "--episodes", "2", "--data-dir", str(tmp_path / "demos")]
        assert script.main(argv + ["--out", str(out)]) == 0
    finally:
        th.set_num_threads(threads)  # the script runs on one thread
    result = json.loads(out.read_text())
    assert result["chain"] == "edited" and result["settings"] == SMOKE_SETTINGS.to_dict()
    rows = result["measurements"]
    assert [row["gradient_steps"] for row in rows] == [2, 5]
    for row in rows:
        assert row["subgoal"] == "wood x 5"  # the hand-edited chain's first subgoal
        collected = np.array(row["collected_per_episode"])
        assert row["episodes"] == len(collected) == 2
        assert row["reached"] == int((collected >= 5).sum())
        assert row["collected_mean"] == pytest.approx(collected.mean())
        assert 1 <= row["length_mean"] <= SMOKE_SETTINGS.eval_max_steps
        assert 0.0 <= row["agreement"] <= 1.0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--checkpoints", "3000", "1500"], "must be positive and increasing"),
        (["--checkpoints", "0", "10"], "must be positive and increasing"),
        (["--episodes", "101"], r"must lie in 1\.\.100"),
        (["--smoke", "--episodes", "3"], r"must lie in 1\.\.2"),
    ],
)
def test_bad_arguments_are_refused_before_any_work(script, tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit):
        script.main(argv + ["--data-dir", str(tmp_path / "demos"), "--out", str(tmp_path / "out.json")])
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "demos").exists() and not (tmp_path / "out.json").exists()


def test_a_chain_that_starts_with_a_made_item_is_refused(script, tmp_path, monkeypatch):
    pytest.importorskip("crafter")
    from sb3_forger.hierarchy import Subgoal, SubgoalChain

    chain_path = tmp_path / "chain.json"
    SubgoalChain([Subgoal("wood_pickaxe", 1), Subgoal("stone", 1)]).save(str(chain_path))
    monkeypatch.setattr(script, "EDITED_CHAIN_PATH", str(chain_path))
    argv = ["--smoke", "--checkpoints", "2", "--episodes", "1", "--data-dir", str(tmp_path / "demos")]
    with pytest.raises(ValueError, match="'wood_pickaxe' is not collected but made or placed"):
        script.main(argv + ["--out", str(tmp_path / "out.json")])
    assert not (tmp_path / "out.json").exists()
