import csv
import dataclasses
import json
import math
import os

import gymnasium as gym
import numpy as np
import pytest
from benchmark_scripts import load_benchmark_script
from gymnasium import spaces
from harness.crafter import (
    CRAFTER_ACHIEVEMENTS,
    PROTOCOL_METHODS,
    PROTOCOL_SMOKE_SETTINGS,
    PROTOCOL_STANDARD_SETTINGS,
    CrafterSettings,
    ProtocolRunSpec,
    TrainingEpisodeRecorder,
    aggregate_protocol,
    crafter_rewards,
    crafter_score,
    load_crafter_records,
    load_protocol_records,
    partial_stats_path,
    protocol_markdown,
    protocol_runs,
    success_rates,
    training_summary,
    with_crafter_rewards,
)
from harness.crafter.demonstrations import _demo_file_name
from harness.crafter.protocol_aggregation import death_timing, score_curve
from harness.crafter.protocol_settings import progress_log_folder
from harness.crafter.training_episodes import achievement_mask, mask_achievements
from harness.runner import grid_status, run_path

from sb3_forger.demonstrations import Episode
from sb3_forger.envs.crafter import INVENTORY_KEYS


def rates_with(**given):
    return {name: float(given.get(name, 0.0)) for name in CRAFTER_ACHIEVEMENTS}


def test_crafter_score_is_crafters_geometric_mean_with_a_one_percent_offset():
    # 100%, 50% and 20% and nineteen 0%: exp(mean ln(1 + s)) - 1 = (101 * 51 * 21)^(1/22) - 1
    rates = rates_with(collect_wood=100, place_table=50, collect_sapling=20)
    assert crafter_score(rates) == pytest.approx((101 * 51 * 21) ** (1 / 22) - 1, rel=1e-12)
    assert crafter_score(rates) == pytest.approx(0.69365, abs=1e-5)
    # crafter's own formula (danijar/crafter analysis/common.py compute_scores), on the same percentages
    percents = np.array([rates[name] for name in CRAFTER_ACHIEVEMENTS])
    assert crafter_score(rates) == pytest.approx(float(np.exp(np.nanmean(np.log(1 + percents))) - 1), rel=1e-12)
    assert crafter_score(rates_with()) == pytest.approx(0.0, abs=1e-12)


def test_success_rates_count_episodes_that_unlocked_each_achievement_at_least_once():
    episodes = [
        {"collect_wood": 2, "place_table": 1},
        {"collect_wood": 1},
        {},
        {"collect_wood": 0, "wake_up": 3},  # a count of 0 is not an unlock
    ]
    masks = [achievement_mask(e) for e in episodes]
    assert mask_achievements(masks[0]) == ["collect_wood", "place_table"]
    assert masks[2] == 0
    rates = success_rates(masks)
    assert rates == rates_with(collect_wood=50.0, place_table=25.0, wake_up=25.0)
    log = {
        "end_step": [10, 30, 35, 60],
        "length": [10, 20, 5, 25],
        "return": [2.0, 1.0, -0.5, 0.5],
        "achievements": masks,
        "death_cause": ["attack", None, "attack", "lava"],
    }
    summary = training_summary(log)
    assert summary["n_episodes"] == 4 and summary["deaths"] == 3
    assert summary["death_causes"] == {"attack": 2, "attack_asleep": 0, "needs": 0, "lava": 1}
    assert summary["length_mean"] == 15.0 and summary["return_mean"] == 0.75
    assert summary["crafter_score"] == pytest.approx((51 * 26 * 26) ** (1 / 22) - 1)
    empty = training_summary({name: [] for name in log})
    assert empty["n_episodes"] == 0 and empty["crafter_score"] is None and empty["achievement_rates"] is None
    with pytest.raises(ValueError, match="unknown achievements"):
        achievement_mask({"collect_gold": 1})


class ScriptedCrafter(gym.Env):
    """Episodes of given lengths, with the infos a Crafter env gives at their last step."""

    observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(17)

    def __init__(self, episodes):
        self.episodes = episodes  # (length, achievements at the end, died)
        self.k = -1
        self.t = 0

    def reset(self, *, seed=None, options=None):
        self.k, self.t = self.k + 1, 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        length, achievements, died = self.episodes[self.k]
        self.t += 1
        done = self.t == length
        info = {
            "achievements": achievements if done else {},
            "inventory": {"health": 0 if done and died else 9},
            "health_lost": {"attack": 9 if done and died else 0},
            "reward": 1.0 if done else 0.0,  # crafter's own reward, whatever the env pays
        }
        return np.zeros(1, np.float32), 0.0, done and died, done and not died, info


def test_recorder_counts_the_episodes_that_end_within_the_budget():
    env = ScriptedCrafter([(3, {"collect_wood": 1}, True), (4, {}, False), (5, {"collect_wood": 2, "place_table": 1}, False)])
    seen = []
    recorder = TrainingEpisodeRecorder(env, budget=8, interval=4, on_interval=lambda r: seen.append((r.steps, len(r.log))))
    recorder.reset()
    for _ in range(12):
        _obs, _reward, terminated, truncated, _info = recorder.step(0)
        if terminated or truncated:
            recorder.reset()
    # episodes end at steps 3 and 7; the third ends at step 12, after the budget of 8: not counted
    columns = recorder.log.to_dict()
    assert columns["end_step"] == [3, 7] and columns["length"] == [3, 4]
    assert columns["achievements"] == [64, 0]  # bit 6 is collect_wood
    assert CRAFTER_ACHIEVEMENTS[6] == "collect_wood"
    assert columns["death_cause"] == ["attack", None] and columns["return"] == [1.0, 1.0]
    assert seen == [(4, 1), (8, 2)]  # every 4 steps within the budget, not at 12
    assert recorder.steps == 12


def hand_episode(healths, achievements, terminated):
    """An episode whose step t leaves the player with healths[t + 1] health and the achievement counts achievements[t]."""
    n = len(achievements)
    inventory = np.zeros((n + 1, len(INVENTORY_KEYS)), np.float32)
    inventory[:, INVENTORY_KEYS.index("health")] = healths
    infos = [
        {"inventory": {"health": int(health)}, "achievements": dict(counts)}
        for health, counts in zip(healths[1:], achievements)
    ]
    return Episode(
        obs={"inventory": inventory},
        acts=np.zeros(n, np.int64),
        rews=np.array([0, 1, 0, 2, 0, 0][:n], np.float32),  # an ObtainDiamond-like reward, replaced
        terminated=terminated,
        infos=infos,
    )


def test_crafter_reward_relabelled_from_the_infos_of_a_hand_made_episode():
    healths = [9, 9, 9, 8, 8, 9, 0]
    achievements = [
        {},
        {"collect_wood": 1},  # first wood: +1
        {"collect_wood": 2},  # more wood: nothing new, and 1 health lost: -0.1
        {"collect_wood": 2, "place_table": 1},  # the table is new: +1
        {"collect_wood": 2, "place_table": 1, "collect_sapling": 1, "place_plant": 1},  # two new at once: +1 once, +0.1
        {"collect_wood": 2, "place_table": 1, "collect_sapling": 1, "place_plant": 1},  # dies: all 9 health lost, -0.9
    ]
    died = hand_episode(healths, achievements, terminated=True)
    expected = [0.0, 1.0, -0.1, 1.0, 1.1, -0.9]
    np.testing.assert_allclose(crafter_rewards(died), expected, atol=1e-6)
    # an ObtainDiamond episode ended by the diamond goes on in crafter's env: it becomes a cut; a death stays terminal
    alive = hand_episode([9, 9, 9, 9], [{}, {"collect_wood": 1}, {"collect_wood": 1, "collect_diamond": 1}], True)
    relabelled = with_crafter_rewards([died, alive])
    assert [e.terminated for e in relabelled] == [True, False]
    np.testing.assert_allclose(relabelled[1].rews, [0.0, 1.0, 1.0])
    assert died.rews.tolist() == [0, 1, 0, 2, 0, 0]  # the input is left as it was
    with pytest.raises(ValueError, match="each step's info"):
        crafter_rewards(Episode(obs=np.zeros((2, 1)), acts=np.zeros(1, np.int64), rews=np.zeros(1), terminated=False))


def test_relabelled_reward_is_crafters_on_a_recorded_demonstration():
    pytest.importorskip("crafter")
    from harness.crafter.demonstrations import demonstrator_actor

    from sb3_forger.experts.rollouts import collect_episodes

    env = gym.make("sb3_forger/CrafterSymbolicObtainDiamond-v0", max_episode_steps=80)
    episode = collect_episodes(env, demonstrator_actor(env, CrafterSettings(), seed=3), 1, seed=10_000)[0]
    env.close()
    # the env reports crafter's own reward in its infos, whatever reward it pays: the relabelling must agree
    assert episode.rews.sum() > 0 and sum(info["reward"] for info in episode.infos) > 0
    np.testing.assert_allclose(crafter_rewards(episode), [info["reward"] for info in episode.infos], atol=1e-6)


def test_settings_keep_older_files_current_and_name_the_demonstrations_env():
    # the pixel benchmark's settings and demonstration files are those of the runs recorded before the field existed
    assert "demo_env_id" not in CrafterSettings().to_dict()
    assert _demo_file_name(CrafterSettings()) == "crafter-benchmark-eps0.1-n100-seed10000-T1000.npz"
    symbolic = _demo_file_name(PROTOCOL_STANDARD_SETTINGS)
    assert symbolic == "crafter-benchmark-CrafterSymbolicObtainDiamond-v0-eps0.1-n100-seed10000-T1000.npz"
    settings = PROTOCOL_STANDARD_SETTINGS
    assert settings.budget == 1_000_000 and settings.train_max_steps == 10_000 and settings.net_arch == [256, 256]
    assert settings.to_dict()["env_id"] == "sb3_forger/CrafterSymbolic-v0"
    assert settings.with_assignments(["env_id=sb3_forger/Crafter-v0"]).env_id == "sb3_forger/Crafter-v0"
    with pytest.raises(ValueError, match="registered Crafter id"):
        settings.with_assignments(["env_id=CartPole-v1"])
    specs = protocol_runs()
    assert [s.run_id for s in specs[:5]] == [f"protocol/{m}/seed0" for m in PROTOCOL_METHODS]
    assert len(specs) == 15 and {s.seed for s in specs} == {0, 1, 2}


def fake_record(method, seed, score, masks, ends, budget=100):
    return {
        "format": "sb3_forger.benchmark.run/1",
        "run_id": f"protocol/{method}/seed{seed}",
        "spec": {"grid": "crafter-protocol", "experiment": "protocol", "method": method, "seed": seed, "settings": {}},
        "grid": "crafter-protocol",
        "method": method,
        "seed": seed,
        "budget": budget,
        "env_steps": budget,
        "train": {
            "n_episodes": len(masks),
            "crafter_score": score,
            "achievement_rates": success_rates(masks),
            "return_mean": 1.0,
            "death_causes": {"attack": 1, "attack_asleep": 0, "needs": 0, "lava": 0},
            # one death, by day (crafter's clock at step 10 of the episode: 1 - cos(pi / 3)^3 = 0.875)
            "episodes": {
                "end_step": ends,
                "achievements": masks,
                "length": [10] * len(masks),
                "death_cause": ["attack"] + [None] * (len(masks) - 1),
            },
        },
        "eval": {"success": dict.fromkeys(TECH, 1), "n_episodes": 10, "deaths": 2, "crafter_score": 0.5},
        "wall_seconds": {"train": 1800.0},
        "steps_per_second": 100.0,
    }


TECH = (
    "collect_wood",
    "place_table",
    "make_wood_pickaxe",
    "collect_stone",
    "collect_coal",
    "make_stone_pickaxe",
    "place_furnace",
    "collect_iron",
    "make_iron_pickaxe",
    "collect_diamond",
)


def test_aggregation_takes_the_mean_and_std_of_the_per_seed_scores():
    wood = achievement_mask({"collect_wood": 1})
    # episodes ending at steps 30 (wood), 60 (nothing) and 90 (wood); windows (0, 50] and (50, 100]
    curve = score_curve({"end_step": [30, 60, 90], "achievements": [wood, 0, wood]}, budget=100, bins=2)
    assert curve == pytest.approx([101 ** (1 / 22) - 1, 51 ** (1 / 22) - 1])
    assert score_curve({"end_step": [30], "achievements": [wood]}, budget=100, bins=2)[1] is None
    records = [
        fake_record("dqn", 0, 1.0, [wood, 0], [30, 90]),
        fake_record("dqn", 1, 3.0, [wood, wood], [30, 90]),
        fake_record("ppo", 0, 2.0, [0], [50]),
    ]
    tables = aggregate_protocol(records, curve_bins=2)
    dqn, ppo = tables["methods"][0], tables["methods"][1]
    assert [row["method"] for row in tables["methods"]] == ["dqn", "ppo"]  # PROTOCOL_METHODS order
    assert dqn["scores"] == {0: 1.0, 1: 3.0} and dqn["score_mean"] == 2.0 and dqn["score_std"] == 1.0  # numpy std, ddof 0
    assert dqn["achievement_rates"]["collect_wood"] == 75.0  # the mean of 50% and 100%
    assert dqn["train_episodes"] == 4 and dqn["eval_success"]["collect_wood"] == 2 and dqn["eval_episodes"] == 20
    # per window the mean of the seeds' scores: seed 0 has wood in 100% then 0%, seed 1 in 100% then 100%
    assert dqn["curve"] == pytest.approx([101 ** (1 / 22) - 1, (101 ** (1 / 22) - 1) / 2])
    assert ppo["curve"][1] is None and ppo["score_std"] == 0.0
    assert dqn["train_hours"] == 1.0


def test_deaths_at_night_are_those_whose_step_is_dark_on_crafters_clock():
    # night is steps 161 to 259 of each 300-step day (daylight below 0.35); players that lived are not deaths
    logs = [
        {"length": [170, 100, 300], "death_cause": ["attack", None, "needs"]},
        {"length": [259, 160, 461], "death_cause": ["attack", "lava", "attack_asleep"]},
    ]
    # deaths at 170 (night), 300 (day: the clock is back at 0.80), 259 (night), 160 (day), 461 (night: 161 of day 2)
    assert death_timing(logs) == {"train_deaths_at_night": 3, "train_death_step_median": 259.0}
    assert death_timing([{"length": [50], "death_cause": [None]}]) == {
        "train_deaths_at_night": 0,
        "train_death_step_median": None,
    }
    wood = achievement_mask({"collect_wood": 1})
    record = fake_record("dqn", 0, 1.0, [wood, wood], [170, 400])
    record["train"]["episodes"].update(length=[170, 230], death_cause=["attack", "attack"])
    record["train"]["death_causes"]["attack"] = 2
    row = aggregate_protocol([record])["methods"][0]
    assert row["train_deaths_at_night"] == 2 and row["train_death_step_median"] == 200.0


def test_the_report_says_a_folders_settings_and_how_far_along_its_chain_each_hierarchy_ended(tmp_path):
    wood = achievement_mask({"collect_wood": 1})
    chain = [{"item": "wood", "count": 9}, {"item": "wood_pickaxe", "count": 1}, {"item": "stone", "count": 1}]
    records = [fake_record("hier", seed, 1.0, [wood, wood], [30, 90]) for seed in (0, 1)]
    records[0]["agent"] = {"chain_subgoals": chain, "train_subgoals_reached_last_episodes": [0, 3, 3]}
    records[1]["agent"] = {"chain_subgoals": chain, "train_subgoals_reached_last_episodes": [0, 1]}
    records.append(fake_record("dqn", 0, 1.0, [wood], [30]))  # a flat agent has no chain
    settings = dataclasses.replace(PROTOCOL_STANDARD_SETTINGS, budget=250_000, restrict_actions=True)
    for record in records:
        # each run's spec as the runner writes it: the flat agent's leaves out restrict_actions
        record["spec"]["settings"] = ProtocolRunSpec("crafter-protocol", record["method"], 0, settings).to_dict()["settings"]
        folder = tmp_path / "runs" / "protocol" / record["method"]
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"seed{record['seed']}.json").write_text(json.dumps(record))
    assert "restrict_actions" not in records[2]["spec"]["settings"] and records[0]["spec"]["settings"]["restrict_actions"]
    rows = {row["method"]: row for row in aggregate_protocol(records)["methods"]}
    assert rows["hier"]["subgoals_reached"] == {0: 2, 1: 1, 3: 2} and rows["dqn"]["subgoals_reached"] == {}
    section = protocol_markdown(str(tmp_path))
    assert "Settings that differ from the protocol's (`--set`): `budget=250000`, `restrict_actions=true`." in section
    assert "(the chain: 1 `wood x 9`, 2 `wood_pickaxe x 1`, 3 `stone x 1`):" in section
    # seed 0 recorded its last 3 episodes, seed 1 its last 2
    assert "when its last training episodes ended (the last 2 to 3 of each seed, summed over seeds)" in section
    assert "| method | 0 | 1 | 2 | 3 |" in section and "| `hier` | 2 | 1 | 0 | 2 |" in section
    assert "| `dqn` | 0 | 1 | 2 | 3 |" not in section and "| `dqn` | 2 |" not in section
    # the deaths table: each record's one death came at step 10, by day
    assert "| `hier` | 2 | 0 | 0 | 0 | 0 (0%) | 10 |" in section


def test_a_folders_settings_are_one_when_only_the_survival_runs_record_more():
    wood = achievement_mask({"collect_wood": 1})
    hier, survival = fake_record("hier", 0, 1.0, [wood], [30]), fake_record("hier-survival", 0, 2.0, [wood], [30])
    hier["spec"]["settings"] = {"budget": 100, "restrict_actions": True}
    survival["spec"]["settings"] = {
        "budget": 100,
        "restrict_actions": True,
        "interruption": "resume",
        "survival_vitals": "health,drink",
    }
    dqn = fake_record("dqn", 0, 1.0, [wood], [30])
    dqn["spec"]["settings"] = {"budget": 100}
    # completed from the runs that record them: one setting, with every method-only setting in it
    assert aggregate_protocol([hier, survival, dqn])["settings"] == [survival["spec"]["settings"]]
    other_budget = fake_record("dqn", 0, 1.0, [wood], [30])
    other_budget["spec"]["settings"] = {"budget": 200}
    assert len(aggregate_protocol([hier, survival, other_budget])["settings"]) == 2
    # two hierarchies that disagree on restrict_actions: nothing to complete the flat agent's with
    unrestricted = fake_record("hier", 1, 1.0, [wood], [30])
    unrestricted["spec"]["settings"] = {"budget": 100}
    settings = aggregate_protocol([hier, unrestricted, dqn])["settings"]
    assert sorted(settings, key=len) == [{"budget": 100}, {"budget": 100, "restrict_actions": True}]


def test_only_the_hierarchies_runs_record_the_hierarchy_settings():
    settings = PROTOCOL_SMOKE_SETTINGS.with_assignments(["restrict_actions=true", "first_subgoal_pretrain_steps=7"])
    specs = {spec.method: spec.to_dict()["settings"] for spec in protocol_runs(seeds=[0], smoke=True, settings=settings)}
    for method in ("hier", "hier-survival"):
        assert specs[method]["restrict_actions"] is True and specs[method]["first_subgoal_pretrain_steps"] == 7
    plain = {spec.method: spec.to_dict()["settings"] for spec in protocol_runs(seeds=[0], smoke=True)}
    for method in ("forger", "dqn", "ppo"):
        # a flat agent does not use them: its spec is the one it has without them, so its run file stays current
        assert specs[method] == plain[method]
        assert "restrict_actions" not in specs[method] and "first_subgoal_pretrain_steps" not in specs[method]


def test_a_run_rewrites_its_partial_statistics_while_it_trains(tmp_path, monkeypatch):
    pytest.importorskip("crafter")
    from harness.crafter import protocol

    spec = protocol_runs(seeds=[0], methods=["dqn"], smoke=True)[0]
    side_file = partial_stats_path(str(tmp_path), spec.run_id)
    seen = []
    write = protocol.write_training_stats

    def spy(path, header, recorder, complete):
        write(path, header, recorder, complete)
        with open(path) as file:  # on disk at once, while the run goes on
            stored = json.load(file)
        seen.append((stored["env_steps"], stored["complete"], stored["n_episodes"]))

    monkeypatch.setattr(protocol, "write_training_stats", spy)
    record = protocol.execute_protocol_run(spec, data_dir=str(tmp_path / "demos"), results_dir=str(tmp_path))
    assert PROTOCOL_SMOKE_SETTINGS.budget == 300 and PROTOCOL_SMOKE_SETTINGS.stats_interval == 100
    assert [(steps, complete) for steps, complete, _ in seen] == [(100, False), (200, False), (300, False), (300, True)]
    assert [n for *_, n in seen] == sorted(n for *_, n in seen)
    assert not os.path.exists(tmp_path / "demos")  # dqn needs no demonstrations
    with open(side_file) as file:
        stored = json.load(file)
    assert stored["run_id"] == "protocol/dqn/seed0" and stored["episodes"] == record["train"]["episodes"]
    lengths, ends = record["train"]["episodes"]["length"], record["train"]["episodes"]["end_step"]
    # every episode is cut at 60 steps: what the budget left after the last counted one is shorter than that
    assert record["env_steps"] == 300 and 0 <= 300 - sum(lengths) < 60 and ends[-1] == sum(lengths)
    assert record["train"]["n_episodes"] == len(lengths) == seen[-1][2]


@pytest.mark.slow
def test_smoke_grid_runs_every_method_to_a_complete_run_file(tmp_path, capsys):
    pytest.importorskip("crafter")
    results, data = tmp_path / "crafter-protocol-smoke", tmp_path / "demos"
    cli = load_benchmark_script("crafter_protocol")
    args = ["--smoke", "--seeds", "0", "--results", str(results), "--data-dir", str(data)]
    assert cli.main(args) == 0
    specs = protocol_runs(seeds=[0], smoke=True)
    assert len(specs) == len(PROTOCOL_METHODS) == 5
    assert len(grid_status(specs, str(results)).done) == 5  # every file complete and current
    records, partials = load_protocol_records(str(results))
    assert [r["run_id"] for r in records] == sorted(spec.run_id for spec in specs) and partials == []
    budget = PROTOCOL_SMOKE_SETTINGS.budget
    for spec, record in zip(sorted(specs, key=lambda s: s.run_id), records):
        train = record["train"]
        assert record["run_id"] == spec.run_id and os.path.isfile(run_path(str(results), spec))
        assert train["n_episodes"] == len(train["episodes"]["end_step"]) >= 1
        assert all(end <= budget for end in train["episodes"]["end_step"])  # PPO plays past the budget: not counted
        assert set(train["achievement_rates"]) == set(CRAFTER_ACHIEVEMENTS) and math.isfinite(train["crafter_score"])
        assert record["eval"]["n_episodes"] == PROTOCOL_SMOKE_SETTINGS.eval_episodes
        with open(partial_stats_path(str(results), spec.run_id)) as file:
            side = json.load(file)
        assert side["complete"] and side["episodes"] == train["episodes"]
    by_method = {r["method"]: r for r in records}
    assert by_method["ppo"]["env_steps"] == 320  # 5 rollouts of 64 steps
    assert "survival" in by_method["hier-survival"]["agent"] and "survival" not in by_method["hier"]["agent"]
    assert len(list(data.glob("*CrafterSymbolicObtainDiamond-v0*.npz"))) == 1  # recorded once, on the symbolic env
    assert load_crafter_records(str(results)) == []  # never mixed into the main benchmark's tables
    # the same command again runs nothing
    capsys.readouterr()
    assert cli.main(args) == 0
    assert "5 runs: 5 done, 0 to run" in capsys.readouterr().out
    section = protocol_markdown(str(results))
    assert all(f"(`{method}`)" in section for method in PROTOCOL_METHODS) and "| PPO | 4.6 ± 0.3 |" in section
    report = load_benchmark_script("report")
    assert report.default_protocol_results(str(tmp_path / "paper")) == []  # the smoke folder gets no section
    assert report.protocol_section(str(results)) == section
    options = [
        "health: health < 4 until 7",
        "drink: drink < 3 until 7",
        "food: food < 3 until 6",
        "energy: energy < 3 until 9",
    ]
    line = "`hier-survival`'s survival options, in priority order: {}."
    assert line.format(", ".join(f"`{option}`" for option in options)) in section
    # the line names the options the runs recorded (a folder may keep only some of them), not the protocol's list
    survival_file = run_path(str(results), next(spec for spec in specs if spec.method == "hier-survival"))
    with open(survival_file) as file:
        record = json.load(file)
    record["agent"]["survival"] = options[:3]
    with open(survival_file, "w") as file:
        json.dump(record, file)
    assert line.format(", ".join(f"`{option}`" for option in options[:3])) in protocol_markdown(str(results))


def test_a_run_writes_the_agents_log_when_asked(tmp_path):
    pytest.importorskip("crafter")
    from harness.crafter import protocol

    settings = dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, log_interval=1)
    assert "log_interval" not in PROTOCOL_SMOKE_SETTINGS.to_dict() and settings.to_dict()["log_interval"] == 1
    spec = protocol_runs(seeds=[0], methods=["hier-survival"], smoke=True, settings=settings)[0]
    record = protocol.execute_protocol_run(spec, data_dir=str(tmp_path / "demos"), results_dir=str(tmp_path))
    log = os.path.join(progress_log_folder(str(tmp_path), spec.run_id), "progress.csv")
    with open(log, newline="") as file:
        rows = list(csv.DictReader(file))
    # the imitating phase's rows, then one row per finished episode (log_interval=1) with the hierarchy's keys and
    # every model's under its prefix
    episode_rows = [row for row in rows if row["time/episodes"]]
    assert [int(row["time/episodes"]) for row in episode_rows] == list(range(1, record["agent"]["agent_episodes"] + 1))
    assert {"hier/subgoals_reached", "subgoal_0/rollout/episodes", "survival_health/rollout/episodes"} <= set(rows[0])
    assert any(row["subgoal_0/pretrain/loss"] for row in rows)
    with pytest.raises(ValueError, match="log_interval"):
        dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, log_interval=-1)


def test_restrict_actions_reaches_the_protocols_hierarchy(tmp_path):
    pytest.importorskip("crafter")
    from harness.crafter.demonstrations import ensure_crafter_demonstrations
    from harness.crafter.protocol import build_protocol_hierarchy

    settings = dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, restrict_actions=True)
    assert "restrict_actions" not in PROTOCOL_SMOKE_SETTINGS.to_dict() and settings.to_dict()["restrict_actions"] is True
    demos = ensure_crafter_demonstrations(settings, str(tmp_path), log=lambda line: None)
    env = gym.make(settings.env_id, max_episode_steps=settings.train_max_steps)
    agent, _ = build_protocol_hierarchy(env, demos, settings, 0, survival=True)
    assert agent.restrict_actions and agent.noop_action == 0
    place_table = 8  # crafter's action ids: 0 noop ... 8 place_table
    wood = agent.chain.items.index("wood")
    assert place_table not in agent.chain[wood].actions
    assert agent.chain.executed_actions(wood, env.action_space.n, 0)[place_table] == 0


def test_first_subgoal_pretrain_steps_reach_the_first_model_only(tmp_path):
    pytest.importorskip("crafter")
    from harness.crafter.demonstrations import ensure_crafter_demonstrations
    from harness.crafter.protocol import build_protocol_hierarchy

    assert "first_subgoal_pretrain_steps" not in PROTOCOL_SMOKE_SETTINGS.to_dict()  # older run files stay current
    settings = PROTOCOL_SMOKE_SETTINGS.with_assignments(["first_subgoal_pretrain_steps=7"])
    assert settings.to_dict()["first_subgoal_pretrain_steps"] == 7
    with pytest.raises(ValueError, match="first_subgoal_pretrain_steps=-1 must be >= 0"):
        dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, first_subgoal_pretrain_steps=-1)
    demos = ensure_crafter_demonstrations(settings, str(tmp_path), log=lambda line: None)
    env = gym.make(settings.env_id, max_episode_steps=settings.train_max_steps)
    agent, info = build_protocol_hierarchy(env, demos, settings, 0, survival=False)
    assert info["subgoal_segments"][0] > 0  # the first subgoal has demonstrations to imitate
    steps = [model.pretrain_steps for model, parts in zip(agent.models, info["subgoal_segments"]) if parts]
    assert steps[0] == 7 and set(steps[1:]) == {PROTOCOL_SMOKE_SETTINGS.subgoal_pretrain_steps} == {2}


def test_interruption_is_in_the_survival_runs_spec_only():
    resume, cut = PROTOCOL_SMOKE_SETTINGS, dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, interruption="cut")
    assert resume.to_dict()["interruption"] == "resume" and "interruption" not in cut.to_dict()
    for settings, expected in ((resume, "resume"), (cut, None)):
        specs = {spec.method: spec.to_dict() for spec in protocol_runs(seeds=[0], smoke=True, settings=settings)}
        assert specs["hier-survival"]["settings"].get("interruption") == expected
        # a hierarchy without options, and the flat agents, never meet an interruption: their specs stay as they were
        assert all("interruption" not in spec["settings"] for method, spec in specs.items() if method != "hier-survival")
    with pytest.raises(ValueError, match="interruption='skip' must be 'resume' or 'cut'"):
        dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, interruption="skip")


def test_interruption_reaches_the_protocols_hierarchy(tmp_path):
    pytest.importorskip("crafter")
    from harness.crafter.demonstrations import ensure_crafter_demonstrations
    from harness.crafter.protocol import build_protocol_hierarchy

    settings = dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, interruption="cut")
    demos = ensure_crafter_demonstrations(settings, str(tmp_path), log=lambda line: None)
    env = gym.make(settings.env_id, max_episode_steps=settings.train_max_steps)
    assert build_protocol_hierarchy(env, demos, settings, 0, survival=True)[0].interruption == "cut"
    assert build_protocol_hierarchy(env, demos, PROTOCOL_SMOKE_SETTINGS, 0, survival=True)[0].interruption == "resume"


def test_survival_vitals_choose_the_options_in_priority_order_and_only_the_survival_runs_record_them(tmp_path):
    no_energy = dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, survival_vitals="food, health,drink")
    # named in any order, kept in the protocol's priority order: health, drink, food (energy dropped)
    assert [str(option) for option in no_energy.survival_options] == [
        "health: health < 4 until 7",
        "drink: drink < 3 until 7",
        "food: food < 3 until 6",
    ]
    assert len(PROTOCOL_SMOKE_SETTINGS.survival_options) == 4
    # every option kept is the default: left out of the settings, so the committed run files stay current
    assert "survival_vitals" not in PROTOCOL_SMOKE_SETTINGS.to_dict()
    assert (
        "survival_vitals"
        not in dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, survival_vitals="energy,food,drink,health").to_dict()
    )
    specs = {spec.method: spec.to_dict() for spec in protocol_runs(seeds=[0], smoke=True, settings=no_energy)}
    assert specs["hier-survival"]["settings"]["survival_vitals"] == "food, health,drink"
    assert all("survival_vitals" not in spec["settings"] for method, spec in specs.items() if method != "hier-survival")
    for bad in ("health,thirst", "", "food,food"):
        with pytest.raises(
            ValueError, match="must name each of its vitals once, comma-separated, from health,drink,food,energy"
        ):
            dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, survival_vitals=bad)
    pytest.importorskip("crafter")
    from harness.crafter.demonstrations import ensure_crafter_demonstrations
    from harness.crafter.protocol import build_protocol_hierarchy

    demos = ensure_crafter_demonstrations(no_energy, str(tmp_path), log=lambda line: None)
    env = gym.make(no_energy.env_id, max_episode_steps=no_energy.train_max_steps)
    agent, info = build_protocol_hierarchy(env, demos, no_energy, 0, survival=True)
    assert [option.vital for option in agent.chain.survival] == ["health", "drink", "food"]
    assert info["survival"] == ["health: health < 4 until 7", "drink: drink < 3 until 7", "food: food < 3 until 6"]


def test_hierarchy_runs_share_a_cached_imitating_phase(tmp_path, monkeypatch):
    pytest.importorskip("crafter")
    from harness.crafter import protocol

    cache = tmp_path / "cache"
    first = dataclasses.replace(PROTOCOL_SMOKE_SETTINGS, imitation_cache=str(cache))
    # only what acts after the imitating phase differs: the second run must find the first run's entry
    second = dataclasses.replace(first, budget=200, restrict_actions=True, interruption="cut", stats_interval=50)
    spec_a = protocol_runs(seeds=[0], methods=["hier"], smoke=True, settings=first)[0]
    spec_b = protocol_runs(seeds=[0], methods=["hier"], smoke=True, settings=second)[0]
    folder = protocol.imitation_cache_folder(first, 0, False, "demos.npz")
    assert folder == protocol.imitation_cache_folder(second, 0, False, "demos.npz")
    assert folder != protocol.imitation_cache_folder(first, 1, False, "demos.npz")
    assert folder != protocol.imitation_cache_folder(first, 0, True, "demos.npz")
    assert folder != protocol.imitation_cache_folder(
        dataclasses.replace(first, subgoal_pretrain_steps=3), 0, False, "demos.npz"
    )

    record_a = protocol.execute_protocol_run(spec_a, data_dir=str(tmp_path / "demos"), results_dir=str(tmp_path / "a"))
    assert record_a["agent"]["imitation_cached"] is False
    scales = record_a["agent"]["reward_scales"]
    assert len(scales) == len(record_a["agent"]["chain_subgoals"]) and all(0.0 < scale <= 1.0 for scale in scales)
    assert min(scales) < 1.0  # a subgoal with segments gets its own factor
    entry = cache / record_a["agent"]["imitation_cache"]
    assert (entry / "hierarchy.json").is_file() and entry.with_name(entry.name + ".json").is_file()

    def no_second_build(*args, **kwargs):
        raise AssertionError("the imitating phase ran again")

    monkeypatch.setattr(protocol, "build_protocol_hierarchy", no_second_build)
    loaded = []
    load = protocol.imitated_hierarchy

    def spy(*args, **kwargs):
        agent, info = load(*args, **kwargs)
        loaded.append(agent)
        return agent, info

    monkeypatch.setattr(protocol, "imitated_hierarchy", spy)
    record_b = protocol.execute_protocol_run(spec_b, data_dir=str(tmp_path / "demos"), results_dir=str(tmp_path / "b"))
    assert record_b["agent"]["imitation_cached"] is True
    assert record_b["agent"]["imitation_cache"] == record_a["agent"]["imitation_cache"]
    assert record_b["agent"]["chain"] == record_a["agent"]["chain"] and record_b["env_steps"] == 200
    (agent,) = loaded
    assert agent.restrict_actions and agent.interruption == "cut"  # the second run's own settings, not the entry's
    # every model's imitating phase is done (models without segments have none), so learn() ran none of it again
    assert all(model.pretrain_steps_done == model.pretrain_steps for model in agent.models)
    assert any(model.pretrain_steps_done == PROTOCOL_SMOKE_SETTINGS.subgoal_pretrain_steps for model in agent.models)
