import csv

import pytest
from benchmark_scripts import load_benchmark_script

FIELDS = ["time/total_timesteps", "time/episodes", "hier/reached_0", "subgoal_0/pretrain/loss"]


def write_log(path, rows):
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        for row in rows:
            writer.writerow({name: row.get(name, "") for name in FIELDS})


def test_each_checkpoint_takes_the_last_episode_row_at_or_before_it(tmp_path, capsys):
    script = load_benchmark_script("hierarchy_log")
    log = tmp_path / "progress.csv"
    rows = [
        {"subgoal_0/pretrain/loss": "0.5"},  # an imitating-phase row: no episode, never chosen
        {"time/total_timesteps": "40", "time/episodes": "1", "hier/reached_0": "0.0"},
        {"time/total_timesteps": "90", "time/episodes": "2", "hier/reached_0": "0.5"},
        {"time/total_timesteps": "130", "time/episodes": "3", "hier/reached_0": "0.25"},
        {"time/total_timesteps": "320", "time/episodes": "4", "hier/reached_0": "0.75"},
    ]
    write_log(log, rows)
    assert script.main([str(log), "--every", "100", "--keys", "hier/reached_0", "subgoal_1/rollout/episodes"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    # by hand: at 100 the row of step 90, at 200 and 300 the row of step 130 (once), at 400 the row of step 320
    assert lines[2:] == ["| 90 | 0.500 | - |", "| 130 | 0.250 | - |", "| 320 | 0.750 | - |"]
    assert lines[0] == "| env steps | hier/reached_0 | subgoal_1/rollout/episodes |"


def test_a_log_without_episodes_and_a_bad_interval_are_clear_errors(tmp_path, capsys):
    script = load_benchmark_script("hierarchy_log")
    log = tmp_path / "progress.csv"
    write_log(log, [{"subgoal_0/pretrain/loss": "0.5"}])
    assert script.main([str(log)]) == 1
    assert "no episode rows" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        script.main([str(log), "--every", "0"])
    assert "every=0 must be >= 1" in capsys.readouterr().err
