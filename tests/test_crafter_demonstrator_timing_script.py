"""benchmarks/crafter_demonstrator_timing.py: when demonstrations pass each subgoal of a chain, against crafter's clock."""

import json

import numpy as np
import pytest
from benchmark_scripts import load_benchmark_script

from sb3_forger.demonstrations import Episode
from sb3_forger.hierarchy import Subgoal, SubgoalChain
from sb3_forger.hierarchy.crafter import CRAFTER_ITEMS

CHAIN = SubgoalChain([Subgoal("wood", 2), Subgoal("stone", 1)])


@pytest.fixture(scope="module")
def script():
    return load_benchmark_script("crafter_demonstrator_timing")


def episode(wood, stone=None, terminated=True):
    """An episode whose inventory after ``t`` steps has ``wood[t]`` wood and ``stone[t]`` stone (nothing else)."""
    inventory = np.zeros((len(wood), len(CRAFTER_ITEMS)), dtype=np.int64)
    inventory[:, CRAFTER_ITEMS.index("wood")] = wood
    inventory[:, CRAFTER_ITEMS.index("stone")] = 0 if stone is None else stone
    steps = len(wood) - 1
    return Episode(
        obs={"inventory": inventory}, acts=np.zeros(steps, dtype=np.int64), rews=np.zeros(steps), terminated=terminated
    )


def test_a_demonstration_passes_each_subgoal_where_the_router_would_hand_over(script):
    # wood reaches 2 after step 3, stone 1 after step 4
    assert script.passing_steps(episode([0, 1, 1, 2, 2, 2], [0, 0, 0, 0, 1, 1]), CHAIN) == [3, 4]
    # stone first (step 1): the router stays on `wood x 2` until step 4, then passes both subgoals at once
    assert script.passing_steps(episode([0, 0, 1, 1, 2], [0, 1, 1, 1, 1]), CHAIN) == [4, 4]
    # wood consumed after step 2 still counts as collected; no stone ever
    assert script.passing_steps(episode([0, 1, 2, 0, 0]), CHAIN) == [2, None]
    assert script.passing_steps(episode([0, 1, 1]), CHAIN) == [None, None]


def test_the_timing_counts_who_passes_before_the_first_night(script):
    assert script.NIGHT_STEPS.start == 161 and script.NIGHT_STEPS.stop == 260  # crafter's clock, daylight < 0.35
    early = episode([0, 1, 2, 2], [0, 0, 0, 1])  # wood x 2 at step 2, stone at step 3
    late_wood = np.minimum(np.arange(201) // 85, 2)  # 1 wood after step 85, 2 after step 170: at night
    late = episode(late_wood, terminated=False)
    dies_at_night = episode(np.zeros(181, dtype=np.int64))  # dies after 180 steps, with nothing
    timing = script.demonstrator_timing([early, late, dies_at_night], CHAIN)
    assert timing["subgoals"] == [
        {"subgoal": "wood x 2", "passed": 2, "step_median": 86.0, "before_first_night": 1},
        {"subgoal": "stone x 1", "passed": 1, "step_median": 3.0, "before_first_night": 1},
    ]
    assert timing["lengths"] == [3, 200, 180] and timing["terminated"] == [True, False, True]
    text = script.markdown(timing)
    assert "| `wood x 2` | 2 | 86 | 1 |" in text and "| `stone x 1` | 1 | 3 | 1 |" in text
    assert "2 of the 3 demonstrations ended in the player's death, 1 before the first night and 1 during it" in text


def test_the_script_writes_its_table_for_the_smoke_demonstrations(script, tmp_path):
    pytest.importorskip("crafter")
    out = tmp_path / "timing.json"
    assert script.main(["--smoke", "--data-dir", str(tmp_path / "demos"), "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["n_demonstrations"] == 2 == len(record["lengths"])
    assert [row["subgoal"] for row in record["subgoals"]] == [
        line.split(". ", 1)[1].split("  [")[0] for line in record["chain"].splitlines()
    ]
    for row in record["subgoals"]:
        assert 0 <= row["before_first_night"] <= row["passed"] <= 2
