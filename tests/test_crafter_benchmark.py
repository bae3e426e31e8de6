import dataclasses
import json
import math
import os

import numpy as np
import pytest
import torch as th
from benchmark_scripts import load_benchmark_script
from gymnasium import spaces
from harness.crafter import (
    CRAFTER_ACHIEVEMENTS,
    CRAFTER_EXPERIMENTS,
    EDITED_CHAIN_PATH,
    SMOKE_SETTINGS,
    STANDARD_SETTINGS,
    CrafterExtractor,
    CrafterRunSpec,
    CrafterSettings,
    clipped_reward,
    count_items,
    crafter_runs,
    crafter_score,
    fight_fragments,
    flat_demonstrations,
    forger_kwargs,
    load_crafter_records,
    stone_chain,
    summarize_episodes,
)
from harness.crafter.training import _flat_env
from harness.runner import grid_status, run_path

from sb3_forger.demonstrations import Episode, save_demonstrations_npz
from sb3_forger.experts.crafter import TECH_TREE
from sb3_forger.forger.schedules import parse_demo_ratio
from sb3_forger.hierarchy import Subgoal, SubgoalChain
from sb3_forger.hierarchy.crafter import CRAFTER_ITEMS


def zero_rates():
    return dict.fromkeys(CRAFTER_ACHIEVEMENTS, 0.0)


def test_achievements_are_crafters():
    crafter = pytest.importorskip("crafter")
    assert sorted(CRAFTER_ACHIEVEMENTS) == sorted(crafter.constants.achievements)
    assert len(CRAFTER_ACHIEVEMENTS) == 22
    assert set(TECH_TREE) <= set(CRAFTER_ACHIEVEMENTS)


def test_crafter_score_hand_computed():
    assert crafter_score(zero_rates()) == pytest.approx(0.0, abs=1e-12)
    assert crafter_score(dict.fromkeys(CRAFTER_ACHIEVEMENTS, 100.0)) == pytest.approx(100.0)
    # one achievement always, the others never: (101 * 1^21)^(1/22) - 1
    rates = zero_rates()
    rates["collect_wood"] = 100.0
    assert crafter_score(rates) == pytest.approx(101 ** (1 / 22) - 1)
    assert crafter_score(rates) == pytest.approx(0.23339, abs=1e-4)
    # 50% and 20%: the geometric mean of 51, 21 and twenty 1s, minus 1
    rates["collect_wood"], rates["place_table"] = 50.0, 20.0
    assert crafter_score(rates) == pytest.approx((51 * 21) ** (1 / 22) - 1)
    # the score is not the arithmetic mean of the rates (which would be 70 / 22 = 3.18)
    assert crafter_score(rates) < 1.0


def test_crafter_score_rejects_bad_input():
    rates = zero_rates()
    del rates["wake_up"]
    with pytest.raises(ValueError, match="missing \\['wake_up'\\]"):
        crafter_score(rates)
    with pytest.raises(ValueError, match="unknown \\['collect_gold'\\]"):
        crafter_score({**zero_rates(), "collect_gold": 1.0})
    with pytest.raises(ValueError, match="percentages"):
        crafter_score({**zero_rates(), "collect_wood": 0.5 * 300})


def hand_episodes():
    # 3 episodes: wood in all, table and wood pickaxe in two, stone in one; a count of 0 does not count
    return [
        {"achievements": {"collect_wood": 3, "place_table": 1, "make_wood_pickaxe": 1, "collect_stone": 2, "eat_cow": 1},
         "return": 15.0, "length": 300, "died": True},
        {"achievements": {"collect_wood": 1, "place_table": 1, "make_wood_pickaxe": 1, "collect_stone": 0},
         "return": 7.0, "length": 200, "died": False},
        {"achievements": {"collect_wood": 2}, "return": 1.0, "length": 100, "died": True},
    ]  # fmt: skip


def test_count_items_counts_episodes_not_achievement_counts():
    counts = count_items(hand_episodes())
    assert list(counts) == list(TECH_TREE)
    expected = dict.fromkeys(TECH_TREE, 0)
    expected.update(collect_wood=3, place_table=2, make_wood_pickaxe=2, collect_stone=1)
    assert counts == expected
    assert count_items(hand_episodes(), ["eat_cow", "wake_up"]) == {"eat_cow": 1, "wake_up": 0}
    with pytest.raises(ValueError, match="no 'achievements'"):
        count_items([{"return": 1.0}])


def test_summary_of_hand_made_episodes():
    summary = summarize_episodes(hand_episodes())
    assert summary["n_episodes"] == 3 and summary["deaths"] == 2
    assert summary["return_mean"] == pytest.approx(23.0 / 3) and summary["length_mean"] == pytest.approx(200.0)
    assert summary["achievement_rates"]["collect_wood"] == pytest.approx(100.0)
    assert summary["achievement_rates"]["collect_stone"] == pytest.approx(100.0 / 3)
    # rates in percent: wood 100, table 200/3, wood pickaxe 200/3, stone 100/3, eat_cow 100/3, 17 others 0
    product = 101 * (1 + 200 / 3) ** 2 * (1 + 100 / 3) ** 2
    assert summary["crafter_score"] == pytest.approx(product ** (1 / 22) - 1)
    with pytest.raises(ValueError, match="no evaluation episodes"):
        summarize_episodes([])


def test_death_cause_is_what_came_last_in_the_step():
    from harness.crafter import death_cause

    none = {"attack": 0, "attack_asleep": 0, "needs": 0, "lava": 0}
    assert death_cause({**none, "needs": 1}) == "needs"
    assert death_cause({**none, "needs": 1, "attack": 2}) == "attack"  # hits come after the needs tick
    assert death_cause({**none, "attack_asleep": 7}) == "attack_asleep"
    assert death_cause({**none, "lava": 4}) == "lava"
    with pytest.raises(ValueError, match="lost no health"):
        death_cause(none)


def test_summary_counts_death_causes_when_recorded():
    lost = [{"attack": 8, "attack_asleep": 0, "needs": 1, "lava": 0}, {"attack": 2, "attack_asleep": 0, "needs": 0, "lava": 0},
            {"attack": 0, "attack_asleep": 7, "needs": 2, "lava": 0}]  # fmt: skip
    causes = ["attack", None, "attack_asleep"]
    episodes = [{**e, "health_lost": h, "death_cause": c} for e, h, c in zip(hand_episodes(), lost, causes, strict=True)]
    summary = summarize_episodes(episodes)
    assert summary["death_causes"] == {"attack": 1, "attack_asleep": 1, "needs": 0, "lava": 0}
    assert summary["health_lost_mean"] == pytest.approx({"attack": 10 / 3, "attack_asleep": 7 / 3, "needs": 1.0, "lava": 0})
    assert "death_causes" not in summarize_episodes(hand_episodes())  # older records: nothing made up


def test_edited_chain_loads_and_validates():
    assert os.path.isfile(EDITED_CHAIN_PATH)
    chain = SubgoalChain.load(EDITED_CHAIN_PATH, known_items=CRAFTER_ITEMS)
    assert [(s.item, s.count) for s in chain] == [
        ("wood", 5),
        ("wood_pickaxe", 1),
        ("stone", 1),
        ("stone_pickaxe", 1),
        ("stone", 5),
        ("coal", 1),
        ("iron", 1),
        ("iron_pickaxe", 1),
        ("diamond", 1),
    ]
    names = dict(chain.action_names)
    assert [names[a] for a in chain[1].actions] == ["place_table", "make_wood_pickaxe"]
    assert [names[a] for a in chain[7].actions] == ["place_table", "place_furnace", "make_iron_pickaxe"]
    # routing by collected counts: 5 wood and a pickaxe -> the first stone subgoal
    assert chain.active_index({"wood": 5, "wood_pickaxe": 1}) == 2
    assert chain.active_index({"wood": 7, "wood_pickaxe": 1, "stone": 3, "stone_pickaxe": 1}) == 4


def test_stone_chain_is_the_prefix_up_to_stone():
    chain = SubgoalChain.load(EDITED_CHAIN_PATH)
    short = stone_chain(chain)
    assert [(s.item, s.count) for s in short] == [("wood", 5), ("wood_pickaxe", 1), ("stone", 1)]
    with pytest.raises(ValueError, match="no stone subgoal"):
        stone_chain(SubgoalChain([Subgoal("wood", 1)]))


def test_runs_order_and_filters():
    specs = crafter_runs(seeds=[0, 1], ablation_seeds=[0, 1, 2])
    ids = [spec.run_id for spec in specs]
    # main first, methods by importance, the untrained rows once; then the ablation, on/off per seed
    n_main = len(CRAFTER_EXPERIMENTS["main"])
    assert ids[:n_main] == [f"main/{m}/seed0" for m in CRAFTER_EXPERIMENTS["main"]]
    assert ids[:n_main][-2:] == ["main/demonstrator/seed0", "main/random/seed0"]
    assert "main/demonstrator/seed1" not in ids and "main/random/seed1" not in ids and "main/hier-extract/seed1" in ids
    assert ids[-6:] == [f"ablation/stone-aug-{arm}/seed{s}" for s in (0, 1, 2) for arm in ("on", "off")]
    assert all(spec.settings == STANDARD_SETTINGS for spec in specs)
    smoke = crafter_runs(experiments=["ablation"], smoke=True)
    assert {spec.grid for spec in smoke} == {"crafter-smoke"} and all(s.settings == SMOKE_SETTINGS for s in smoke)
    assert len(smoke) == 6
    assert [s.run_id for s in crafter_runs(methods=["dqn"], ablation_seeds=[])] == ["main/dqn/seed0", "main/dqn/seed1"]
    with pytest.raises(ValueError, match="unknown Crafter methods"):
        crafter_runs(methods=["ppo"])
    with pytest.raises(ValueError, match="unknown Crafter experiments"):
        crafter_runs(experiments=["speed"])
    with pytest.raises(ValueError, match="distinct non-negative"):
        crafter_runs(seeds=[0, 0])
    with pytest.raises(ValueError, match="not part of experiment 'main'"):
        CrafterRunSpec("crafter", "main", "stone-aug-on", 0, STANDARD_SETTINGS)


def test_fight_fragments_end_at_each_won_fight_and_merge_when_they_overlap():
    n = 12
    # defeats counted in the info after steps 0 (zombie), 4 and 5 (zombies), 11 (a skeleton, the last step)
    zombies = np.cumsum(np.isin(np.arange(n), [0, 4, 5]))
    skeletons = np.cumsum(np.arange(n) == 11)
    infos = [{"achievements": {"defeat_zombie": int(z), "defeat_skeleton": int(s)}} for z, s in zip(zombies, skeletons)]
    obs = {"pov": np.zeros((n + 1, 2, 2, 3), np.uint8), "inventory": np.arange(n + 1)[:, None].repeat(16, 1)}
    episode = Episode(obs=obs, acts=np.arange(n) % 17, rews=np.zeros(n, np.float32), terminated=True, infos=infos)
    fragments = fight_fragments([episode], window=3)
    # windows [0, 0] (cut by the episode's start), [2, 4] and [3, 5] (merged), [9, 11]
    assert [(int(f.obs["inventory"][0, 0]), len(f)) for f in fragments] == [(0, 1), (2, 4), (9, 3)]
    np.testing.assert_array_equal(fragments[1].acts, [2, 3, 4, 5])
    assert [f.terminated for f in fragments] == [False, False, True]  # only the one that ends the episode
    # one step per fight: the adjacent steps 4 and 5 still make one piece
    assert [(int(f.obs["inventory"][0, 0]), len(f)) for f in fight_fragments([episode], window=1)] == [(0, 1), (4, 2), (11, 1)]
    assert fight_fragments([dataclasses.replace(episode, infos=[{"achievements": {}}] * n)]) == []
    with pytest.raises(ValueError, match="demonstrations\\[0\\] has no achievements"):
        fight_fragments([dataclasses.replace(episode, infos=None)])
    with pytest.raises(ValueError, match="window=0 must be >= 1"):
        fight_fragments([episode], window=0)


def test_settings_are_checked():
    assert len(STANDARD_SETTINGS.eval_seeds) >= 100
    assert STANDARD_SETTINGS.eval_seeds[:2] == [1_000_000, 1_000_001]
    with pytest.raises(ValueError, match="eval_epsilon=1.5 must lie in"):
        CrafterSettings(eval_epsilon=1.5)
    with pytest.raises(ValueError, match="eval_episodes=0 must be >= 1"):
        CrafterSettings(eval_episodes=0)
    with pytest.raises(ValueError, match="ablation_eval_episodes=20 exceeds eval_episodes=10"):
        CrafterSettings(eval_episodes=10)
    # a spec's stored form holds every setting, so a changed setting makes its run file stale
    changed = CrafterRunSpec("crafter", "main", "dqn", 0, CrafterSettings(budget=10))
    assert changed.to_dict() != CrafterRunSpec("crafter", "main", "dqn", 0, STANDARD_SETTINGS).to_dict()
    assert json.loads(json.dumps(changed.to_dict()))["settings"]["budget"] == 10


def test_demo_ratio_floor_reaches_every_forger_and_leaves_older_run_files_current():
    results = os.path.join(os.path.dirname(__file__), os.pardir, "benchmarks", "results", "crafter")
    # the committed runs were written before the floor existed; at 0 it is not stored, so they are still done
    specs = crafter_runs(seeds=[0, 1], experiments=["main"], methods=["dqn", "hier-extract"], settings=STANDARD_SETTINGS)
    status = grid_status(specs, results)
    assert (len(status.done), status.todo, status.stale) == (4, [], [])
    floored = STANDARD_SETTINGS.with_assignments(["demo_ratio_floor=0.1"])
    assert json.loads(json.dumps(floored.to_dict()))["demo_ratio_floor"] == 0.1
    assert [s.run_id for s in grid_status(crafter_runs(seeds=[0], methods=["dqn"], settings=floored), results).stale] == [
        "main/dqn/seed0"
    ]
    # the share falls by 0.9 / 30 per episode to 0.1 at episode 30 and stays there; without a floor it ends at 0
    schedule = parse_demo_ratio(forger_kwargs(floored, pretrain_steps=0)["demo_ratio"])
    assert [schedule.value(episodes=k, timesteps=0) for k in (0, 15, 30, 100)] == pytest.approx([1.0, 0.55, 0.1, 0.1])
    schedule = parse_demo_ratio(forger_kwargs(STANDARD_SETTINGS, pretrain_steps=0)["demo_ratio"])
    assert [schedule.value(episodes=k, timesteps=0) for k in (15, 30, 100)] == pytest.approx([0.5, 0.0, 0.0])
    with pytest.raises(ValueError, match="demo_ratio_floor=1.5 must lie in"):
        CrafterSettings(demo_ratio_floor=1.5)


def test_margin_temperature_is_a_setting_the_run_files_record():
    results = os.path.join(os.path.dirname(__file__), os.pardir, "benchmarks", "results", "crafter")
    # the committed runs trained with the hard max before the setting existed: at 0 it is not stored, so they are done
    assert forger_kwargs(STANDARD_SETTINGS, pretrain_steps=0)["margin_temperature"] == 0.0
    assert "margin_temperature" not in STANDARD_SETTINGS.to_dict()
    specs = crafter_runs(seeds=[0], experiments=["main"], methods=["forger"], settings=STANDARD_SETTINGS)
    assert (len(grid_status(specs, results).done), grid_status(specs, results).stale) == (1, [])
    smooth = STANDARD_SETTINGS.with_assignments(["margin_temperature=0.1"])
    assert forger_kwargs(smooth, pretrain_steps=0)["margin_temperature"] == 0.1
    assert json.loads(json.dumps(smooth.to_dict()))["margin_temperature"] == 0.1
    stale = grid_status(crafter_runs(seeds=[0], experiments=["main"], methods=["forger"], settings=smooth), results).stale
    assert [spec.run_id for spec in stale] == ["main/forger/seed0"]
    with pytest.raises(ValueError, match="margin_temperature=-0.1 must be >= 0"):
        CrafterSettings(margin_temperature=-0.1)


def test_settings_from_command_line_assignments(tmp_path, capsys):
    changed = STANDARD_SETTINGS.with_assignments(["budget=200000", " learning_rate = 1e-4", "clip_flat_reward=FALSE"])
    assert (changed.budget, changed.learning_rate, changed.clip_flat_reward) == (200_000, 1e-4, False)
    assert dataclasses.replace(changed, budget=10_000, learning_rate=2.5e-4, clip_flat_reward=True) == STANDARD_SETTINGS
    assert STANDARD_SETTINGS.with_assignments([]) == STANDARD_SETTINGS
    for assignment, message in (
        ("budget", "write it as name=value"),
        ("=3", "write it as name=value"),
        ("budgets=3", "unknown Crafter setting 'budgets'"),
        ("budget=2e5", "budget takes an integer, not '2e5'"),
        ("clip_flat_reward=1", "clip_flat_reward takes true or false"),
        ("eval_epsilon=2", "eval_epsilon=2.0 must lie in"),
    ):
        with pytest.raises(ValueError, match=message):
            STANDARD_SETTINGS.with_assignments([assignment])
    cli = load_benchmark_script("crafter_hierarchy")
    results = str(tmp_path / "results")
    assert cli.main(["--set", "budget=20000", "--results", results, "--seeds", "0", "--experiments", "main", "--dry-run"]) == 0
    assert f"{len(CRAFTER_EXPERIMENTS['main'])} runs in" in capsys.readouterr().out
    for argv, message in (
        (["--set", "budget=20000", "--dry-run"], "a --results folder of their own"),
        (["--set", "budget=x", "--results", results], "budget takes an integer"),
    ):
        with pytest.raises(SystemExit):
            cli.main(argv)
        assert message in capsys.readouterr().err


def test_extractor_shapes():
    space = spaces.Dict(
        {
            "pov": spaces.Box(0, 255, (3, 64, 64), np.uint8),
            "inventory": spaces.Box(0.0, 9.0, (16,), np.float32),
        }
    )
    extractor = CrafterExtractor(space, cnn_features=20, inventory_features=4)
    assert extractor.features_dim == 24
    out = extractor({"pov": th.rand(5, 3, 64, 64), "inventory": th.ones(5, 16)})
    assert out.shape == (5, 24)
    with pytest.raises(ValueError, match="Dict\\(pov, inventory\\)"):
        CrafterExtractor(spaces.Dict({"pov": space["pov"]}))


def test_flat_agents_learn_from_the_clipped_reward(tmp_path):
    assert [clipped_reward(r) for r in (0.0, 1.0, 32.0, 1024.0, -1.0)] == [0.0, 1.0, 1.0, 1.0, -1.0]
    signs = clipped_reward(np.array([[0.0, 2.0], [-0.5, 1024.0]]))
    assert signs.dtype == np.float32 and signs.tolist() == [[0.0, 1.0], [-1.0, 1.0]]
    episode = Episode(
        obs=np.zeros((4, 2), np.float32), acts=np.zeros(3, np.int64), rews=np.array([0, 32, 1], np.float32), terminated=True
    )
    path = str(tmp_path / "demos.npz")
    save_demonstrations_npz([episode], path)
    assert flat_demonstrations(path, CrafterSettings())[0].rews.tolist() == [0.0, 1.0, 1.0]
    assert flat_demonstrations(path, CrafterSettings(clip_flat_reward=False)) == path  # the file, rewards untouched
    with pytest.raises(ValueError, match="clip_flat_reward=1 must be True or False"):
        CrafterSettings(clip_flat_reward=1)  # type: ignore[arg-type]
    pytest.importorskip("crafter")
    env = _flat_env(SMOKE_SETTINGS)
    assert env.reward(64.0) == 1.0 and env.reward(0.0) == 0.0  # type: ignore[attr-defined]
    unclipped = _flat_env(CrafterSettings(clip_flat_reward=False))
    assert not hasattr(unclipped, "reward")
    env.close()
    unclipped.close()


def test_smoke_runs_resume(tmp_path, capsys):
    pytest.importorskip("crafter")
    results, data = tmp_path / "results", tmp_path / "demos"
    cli = load_benchmark_script("crafter_hierarchy")
    args = ["--smoke", "--experiments", "main", "--methods", "demonstrator", "--seeds", "0", "1", "--results", str(results)]
    args += ["--data-dir", str(data)]
    assert cli.main(args) == 0
    specs = crafter_runs(seeds=[0, 1], experiments=["main"], methods=["demonstrator"], smoke=True)
    assert len(specs) == 1  # the demonstrator is not trained: one run whatever the seeds
    paths = [run_path(str(results), spec) for spec in specs]
    assert all(os.path.isfile(path) for path in paths)
    records = load_crafter_records(str(results))
    assert [r["run_id"] for r in records] == ["main/demonstrator/seed0"]
    for record in records:
        assert record["n_episodes"] == SMOKE_SETTINGS.eval_episodes == len(record["episodes"])
        assert record["success"] == count_items(record["episodes"])
        assert [e["seed"] for e in record["episodes"]] == SMOKE_SETTINGS.eval_seeds
        assert all(e["length"] <= SMOKE_SETTINGS.eval_max_steps for e in record["episodes"])
        assert math.isfinite(record["crafter_score"])
    assert len(list(data.glob("*.npz"))) == 1  # recorded once, shared by the runs
    # the same command again runs nothing and leaves the files as they are
    stamps = [os.stat(path).st_mtime_ns for path in paths]
    capsys.readouterr()
    assert cli.main(args) == 0
    assert "1 runs: 1 done, 0 to run" in capsys.readouterr().out
    assert [os.stat(path).st_mtime_ns for path in paths] == stamps
    assert not grid_status(specs, str(results)).todo
    # a lost file is run again; a file of other settings is stale (the command stops rather than mix settings)
    with open(paths[0]) as file:
        record = json.load(file)
    record["spec"]["settings"]["budget"] += 1
    with open(paths[0], "w") as file:
        json.dump(record, file)
    assert [s.run_id for s in grid_status(specs, str(results)).stale] == ["main/demonstrator/seed0"]
    with pytest.raises(ValueError, match="hold another spec"):
        cli.main(args)
    os.remove(paths[0])
    assert [s.run_id for s in grid_status(specs, str(results)).todo] == ["main/demonstrator/seed0"]


def test_random_row_replays_seeded_uniform_actions(tmp_path):
    pytest.importorskip("crafter")
    import gymnasium as gym
    from harness.crafter import ENV_ID, execute_crafter_run

    spec = CrafterRunSpec("crafter-smoke", "main", "random", 1, SMOKE_SETTINGS)
    record = execute_crafter_run(spec, data_dir=str(tmp_path))
    assert record["budget"] == 0 and record["method_label"] == "Uniformly random actions"
    # replayed by hand: one generator seeded with the pool's first seed + the run's seed, drawn once per step
    rng = np.random.default_rng(SMOKE_SETTINGS.eval_first_seed + 1)
    env = gym.make(ENV_ID, max_episode_steps=SMOKE_SETTINGS.eval_max_steps)
    for episode, seed in zip(record["episodes"], SMOKE_SETTINGS.eval_seeds, strict=True):
        env.reset(seed=seed)
        length, done = 0, False
        while not done:
            _obs, _reward, terminated, truncated, info = env.step(int(rng.integers(17)))
            length, done = length + 1, terminated or truncated
        assert episode["seed"] == seed and episode["length"] == length
        assert episode["achievements"] == {name: int(count) for name, count in info["achievements"].items()}
        assert episode["died"] == (info["inventory"]["health"] == 0)
        # the player starts with 9 health: a death lost at least that much (more if it regained some on the way)
        assert sum(episode["health_lost"].values()) >= (9 if episode["died"] else 9 - info["inventory"]["health"])
        assert (episode["death_cause"] is None) == (not episode["died"])
    env.close()


def test_greedy_agreement_counts_steps_whose_argmax_is_the_recorded_action():
    from types import SimpleNamespace

    from harness.crafter import greedy_agreement

    space = spaces.Dict({"inventory": spaces.Box(0, 16, (2,), np.float32)})

    def q_net(obs):  # Q peaks at the action written in the first inventory entry
        return th.nn.functional.one_hot(obs["inventory"][:, 0].long(), 17).float()

    policy = SimpleNamespace(q_net=q_net, obs_to_tensor=lambda obs: ({k: th.as_tensor(v) for k, v in obs.items()}, True))
    model = SimpleNamespace(observation_space=space, policy=policy)

    def episode(greedy, recorded):
        inventory = np.zeros((len(greedy) + 1, 2), np.float32)
        inventory[:-1, 0] = greedy
        return Episode({"inventory": inventory}, np.array(recorded), np.zeros(len(recorded), np.float32), False)

    # 2 of 3 and 1 of 2 steps agree; chunks of 2 cut across the episodes
    episodes = [episode([5, 1, 3], [5, 2, 3]), episode([0, 16], [4, 16])]
    assert greedy_agreement(model, episodes, chunk=2) == pytest.approx(3 / 5)


def test_two_proportion_z_hand_computed():
    from harness.crafter import two_proportion_z

    # 30/100 vs 5/100: pooled p = 0.175, se = sqrt(0.175 * 0.825 * 0.02) = 0.053735
    assert two_proportion_z(30, 100, 5, 100) == pytest.approx(0.25 / 0.053735, rel=1e-4)
    assert two_proportion_z(5, 100, 30, 100) == pytest.approx(-0.25 / 0.053735, rel=1e-4)
    assert two_proportion_z(0, 100, 0, 100) == 0.0 and two_proportion_z(7, 7, 3, 3) == 0.0
    with pytest.raises(ValueError, match="0 <= k <= n"):
        two_proportion_z(5, 4, 0, 4)


def fake_record(method, seed, success, n=100, experiment="main", chain=None):
    spec = CrafterRunSpec("crafter", experiment, method, seed, STANDARD_SETTINGS)
    full = dict.fromkeys(TECH_TREE, 0)
    full.update(success)
    return {
        "format": "sb3_forger.benchmark.run/1",
        "run_id": spec.run_id,
        "spec": spec.to_dict(),
        "grid": "crafter",
        "experiment": experiment,
        "method": method,
        "seed": seed,
        "budget": STANDARD_SETTINGS.budget,
        "n_episodes": n,
        "success": full,
        "crafter_score": 2.5,
        "return_mean": 10.0,
        "length_mean": 150.0,
        "deaths": n - 1,
        "wall_seconds": {"demonstrations": 0.0, "train": 1800.0, "eval": 1800.0},
        "train": {"chain": chain} if chain else {},
    }


def test_crafter_report_section(tmp_path):
    pytest.importorskip("matplotlib")
    from harness.crafter import aggregate_crafter, missing_runs

    results, out = tmp_path / "results", tmp_path / "out"
    (results / "paper" / "runs").mkdir(parents=True)
    deep = {"make_stone_pickaxe": 30, "collect_iron": 20, "make_iron_pickaxe": 10}
    records = [
        {
            **fake_record("hier-edited", 0, {"collect_wood": 90, **deep}, chain="1. wood x 5"),
            "death_causes": {"attack": 60, "attack_asleep": 9, "needs": 20, "lava": 10},
        },
        fake_record("hier-extract", 0, {"collect_wood": 80, "make_stone_pickaxe": 6}),
        fake_record("forger", 0, {"collect_wood": 70, "make_stone_pickaxe": 5}),
        fake_record("dqn", 0, {"collect_wood": 10}),
        {
            **fake_record("stone-aug-on", 0, {"collect_stone": 4}, n=20, experiment="ablation"),
            "death_causes": {"attack": 15, "attack_asleep": 1, "needs": 2, "lava": 1},
        },
        fake_record("stone-aug-on", 1, {"collect_stone": 6}, n=20, experiment="ablation"),
    ]
    for record in records:
        path = run_path(str(results / "crafter"), CrafterRunSpec(**{**record["spec"], "settings": STANDARD_SETTINGS}))
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as file:
            json.dump(record, file)
    tables = aggregate_crafter(load_crafter_records(str(results / "crafter")))
    verdicts = {v["hier"]: v for v in tables["verdicts"]}
    # 30 vs 5 (z 4.65), 20 vs 0, 10 vs 0 (z 3.24): clearly more than both flat agents
    assert verdicts["hier-edited"]["held"]
    # 6 vs 5 stone pickaxes is more, not clearly more; 0 vs 0 iron is not more
    assert not verdicts["hier-extract"]["held"]
    [on] = tables["ablation"]
    assert on["stone"] == 10 and on["n_episodes"] == 40 and on["seeds"] == [0, 1]
    # only seed 0 recorded its causes: 19 of its 20 episodes ended in death
    assert on["death_causes"] == {"attack": 15, "attack_asleep": 1, "needs": 2, "lava": 1} and on["death_cause_episodes"] == 20
    rows = {row["method"]: row for row in tables["main"]}
    assert rows["hier-edited"]["death_causes"] == {"attack": 60, "attack_asleep": 9, "needs": 20, "lava": 10}
    assert rows["hier-edited"]["death_cause_episodes"] == 100
    assert rows["dqn"]["death_causes"] is None and rows["dqn"]["death_cause_episodes"] == 0
    assert missing_runs(load_crafter_records(str(results / "crafter")))[:3] == [
        "main/hier-extract-health/seed0",
        "main/hier-extract-fights/seed0",
        "main/demonstrator/seed0",
    ]

    scale = {"settings": {"n_demos": 100}, "measurements": []}
    for reward, agreement, td, nstep, margin in (
        ("obtain_diamond", 0.0754, 20.6, 836.9, 1.74),
        ("sign", 0.4976, 0.053, 0.133, 0.297),
    ):
        losses = {"td_loss": td, "nstep_loss": nstep, "margin_loss": margin, "l2_loss": 1.0}
        scale["measurements"].append({"reward": reward, "gradient_steps": 3000, "agreement": agreement, "losses": losses})
    (results / "crafter" / "reward_scale.json").write_text(json.dumps(scale))
    first = {"chain": "edited", "settings": STANDARD_SETTINGS.to_dict(), "measurements": []}
    for steps, agreement, reached, collected, length in ((1500, 0.287, 0, 1.4, 157.2), (12000, 0.5125, 3, 2.85, 181.6)):
        row = {"gradient_steps": steps, "subgoal": "wood x 5", "agreement": agreement, "reached": reached, "episodes": 20}
        first["measurements"].append({**row, "collected_mean": collected, "length_mean": length})
    (results / "crafter" / "first_subgoal.json").write_text(json.dumps(first))

    (results / "crafter-50k").mkdir()  # a plan that has started and written no run yet: no section, no blank lines
    (results / "crafter-50k" / "run.log").write_text("6 runs: 0 done, 6 to run\n")
    plans = [str(results / "crafter-50k"), str(results / "crafter")]
    arguments = ["--results", str(results / "paper"), "--out", str(out), "--reps", "50", "--crafter-results", *plans]
    assert load_benchmark_script("report").main(arguments) == 0
    text = (out / "REPORT.md").read_text()
    assert "crafter-50k" not in text and "\n\n\n" not in text
    assert "## Crafter: HierarchicalForgER on ObtainDiamond" in text
    assert "| obtain_diamond | 3,000 | 7.5% | 20.6 | 837 | 1.74 |" in text
    assert "| sign | 3,000 | 49.8% | 0.053 | 0.133 | 0.297 |" in text
    assert "The first subgoal model (`wood x 5`) of a hierarchy on the edited chain" in text
    assert "| 1,500 | 28.7% | 0/20 | 1.40 | 157 |" in text and "| 12,000 | 51.2% | 3/20 | 2.85 | 182 |" in text
    row = next(line for line in text.splitlines() if "(`hier-edited`) |" in line)
    assert row.startswith("| HierarchicalForgER, hand-edited chain (ForgER++) (`hier-edited`) | 0 | 90/100 | 0/100 |")
    assert "| 30/100 | 0/100 | 20/100 | 10/100 | 0/100 | 2.50 | 10.0 | 150 | 99/100 | 30 + 30 min |" in row
    assert "- `hier-edited`: **held**" in text and "stone pickaxe 30 vs 5 (z 4.7)" in text
    assert "- `hier-extract`: **did not hold**" in text
    from sb3_forger.envs.crafter import HEALTH_LOSS_CAUSES

    assert tuple(load_benchmark_script("report").DEATH_CAUSE_LABELS) == HEALTH_LOSS_CAUSES  # a column per cause
    causes_row = "| 100 | 60/100 | 9/100 | 20/100 | 10/100 | 1/100 |"
    assert f"| HierarchicalForgER, hand-edited chain (ForgER++) (`hier-edited`) {causes_row}" in text
    assert "have none: `hier-extract`, `forger`, `dqn` (all or some of their seeds)." in text
    assert "No learned agent obtained a deep item" not in text  # hier-edited did
    assert "4/20 (seed 0), 6/20 (seed 1) | 10/40 |" in text
    assert "| stone subgoal, augmentation on (`stone-aug-on`) | 20 | 15/20 | 1/20 | 2/20 | 1/20 | 1/20 |" in text
    # the plan: main on seeds 0 and 1 (the demonstrator once), the ablation on seeds 0-2
    missing = "`main/hier-extract-health/seed0`, `main/hier-extract-fights/seed0`, `main/demonstrator/seed0`, "
    missing += "`main/random/seed0`, " + ", ".join(
        f"`main/{m}/seed1`"
        for m in ("hier-extract", "forger", "dqn", "hier-edited", "hier-extract-health", "hier-extract-fights")
    )
    missing += ", `ablation/stone-aug-off/seed0`, `ablation/stone-aug-off/seed1`, `ablation/stone-aug-on/seed2`, "
    missing += "`ablation/stone-aug-off/seed2`."
    assert f"**Missing runs** (14 of the plan): {missing}" in text
    assert "1. wood x 5" in text
    plot = results / "crafter" / "plots" / "crafter_items.png"
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "](../results/crafter/plots/crafter_items.png)" in text


def test_report_compares_each_variant_with_the_same_hierarchy_without_its_change():
    report = load_benchmark_script("report")

    def row(method, success, length, deaths, score):
        success = {**dict.fromkeys(TECH_TREE, 0), **success}
        return dict(method=method, seeds=[0], n_episodes=100, success=success, length_mean=length, deaths=deaths,
                    crafter_score=score)  # fmt: skip

    plain = row("hier-extract", {"collect_stone": 10, "make_stone_pickaxe": 6}, 180.0, 100, 6.0)
    penalised = row("hier-extract-health", {"collect_stone": 30, "make_stone_pickaxe": 6, "collect_iron": 1}, 250.4, 90, 7.25)
    fights = row("hier-extract-fights", {"collect_stone": 10, "make_stone_pickaxe": 2}, 179.6, 100, 5.5)
    assert report._variant_lines([plain]) == []
    [text, blank] = report._variant_lines([plain, penalised])
    assert blank == "" and "lose 0.1 of pseudo-reward per health point lost" in text
    # stone 30 vs 10 of 100: pooled 0.2, z = 0.2 / sqrt(0.2 * 0.8 * 0.02) = 3.54; iron 1 vs 0: z = 0.01 / 0.009975 = 1.0
    assert "episodes last 250 vs 180 steps on average and end in death in 90/100 vs 100/100" in text
    assert "stone 30 vs 10 (z 3.5), stone pickaxe 6 vs 6 (z 0.0), iron 1 vs 0 (z 1.0), iron pickaxe 0 vs 0 (z 0.0)" in text
    assert text.endswith("Crafter score 7.25 vs 6.00.")
    [alone, _] = report._variant_lines([penalised])
    assert "Against" not in alone
    # in the table's order of methods, each against hier-extract; stone pickaxe 2 vs 6: pooled 0.04,
    # z = -0.04 / sqrt(0.04 * 0.96 * 0.02) = -1.44
    [health_text, _, fights_text, _] = report._variant_lines([fights, plain, penalised])
    assert health_text == text and "the 8 steps up to each defeat of a zombie or skeleton" in fights_text
    assert "episodes last 180 vs 180 steps" in fights_text and "stone pickaxe 2 vs 6 (z -1.4)" in fights_text


def test_first_subgoal_counts_episodes_that_collected_its_item_that_often():
    from harness.crafter import aggregate_crafter

    def episodes(*wood):
        return [{"achievements": {"collect_wood": n, "collect_stone": 0}} for n in wood]

    train = {"chain_subgoals": [{"item": "wood", "count": 5}, {"item": "wood_pickaxe", "count": 1}]}
    records = [
        {
            **fake_record("hier-edited", 0, {}),
            "episodes": episodes(5, 4, 9),
            "train": {**train, "train_subgoals_reached_last_episodes": [0, 2, 0]},
        },
        {
            **fake_record("hier-edited", 1, {}),
            "episodes": episodes(0, 6),
            "train": {**train, "train_subgoals_reached_last_episodes": [1]},
        },
        {**fake_record("forger", 0, {}), "episodes": episodes(4, 4, 5, 12)},
        {**fake_record("dqn", 0, {})},  # no episodes recorded: left out
        # the extracted chain starts with a crafted item: no collect count to compare
        {
            **fake_record("hier-extract", 0, {}),
            "episodes": episodes(9),
            "train": {"chain_subgoals": [{"item": "table", "count": 1}]},
        },
    ]
    [first] = aggregate_crafter(records)["first_subgoals"]
    assert (first["hier"], first["item"], first["count"]) == ("hier-edited", "wood", 5)
    # wood >= 5: 5 and 9 of (5, 4, 9), 6 of (0, 6); 5 and 12 of (4, 4, 5, 12); the other hierarchy's 9
    assert first["collected"] == {
        "hier-extract": {"episodes": 1, "n": 1},
        "hier-edited": {"episodes": 3, "n": 5},
        "forger": {"episodes": 2, "n": 4},
    }
    assert (first["train_past_first"], first["train_episodes"]) == (2, 4)


def test_first_step_median_pools_the_seeds_and_skips_episodes_without_the_item():
    from harness.crafter import aggregate_crafter

    def episodes(*first_steps):
        return [{"achievements": {}, "first_step": steps} for steps in first_steps]

    records = [
        {**fake_record("hier-edited", 0, {}), "episodes": episodes({"collect_wood": 7, "place_table": 40}, {})},
        {
            **fake_record("hier-edited", 1, {}),
            "episodes": episodes({"collect_wood": 3}, {"collect_wood": 20, "place_table": 61, "collect_iron": 150}),
        },
        {**fake_record("forger", 0, {}), "episodes": [{"achievements": {}}]},  # written before first steps were kept
    ]
    rows = {row["method"]: row for row in aggregate_crafter(records)["main"]}
    steps = rows["hier-edited"]["first_step_median"]
    # wood in 3 of the 4 episodes (7, 3, 20): median 7; table at 40 and 61: median 50.5; iron once at 150
    assert (steps["collect_wood"], steps["place_table"], steps["collect_iron"]) == (7.0, 50.5, 150.0)
    assert steps["make_wood_pickaxe"] is None and steps["collect_diamond"] is None
    assert rows["forger"]["first_step_median"] is None

    lines = load_benchmark_script("report")._first_step_lines(list(rows.values()))
    [hier_line] = [line for line in lines if "`hier-edited`" in line]
    assert hier_line.startswith("| HierarchicalForgER, hand-edited chain (ForgER++) (`hier-edited`) | 7 | 50.5 | — |")
    assert "150 |" in hier_line and not any("`forger`" in line for line in lines)


def test_crafter_report_says_when_no_agent_gets_deep(tmp_path):
    pytest.importorskip("matplotlib")
    results = tmp_path / "crafter"

    def write(record):
        path = run_path(str(results), CrafterRunSpec("crafter", "main", record["method"], 0, STANDARD_SETTINGS))
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as file:
            json.dump(record, file)

    write(fake_record("hier-edited", 0, {"collect_wood": 30, "place_table": 3}))
    section = load_benchmark_script("report").crafter_section
    alone = section(str(results), str(tmp_path))  # nothing to compare with yet
    assert "- `hier-edited`: **not decided** (no run of `forger`, `dqn` yet).\n" in alone
    write(fake_record("forger", 0, {"collect_wood": 20}))
    text = section(str(results), str(tmp_path))
    assert "- `hier-edited`: **not decided** (no run of `dqn` yet); against `forger`: stone pickaxe 0 vs 0 (z 0.0)" in text
    assert "No learned agent obtained a deep item in any evaluation episode (none got further than the table)" in text
    assert "Survival:" not in text  # no random row to compare with
    write({**fake_record("random", 0, {"collect_wood": 9}), "length_mean": 155.4, "deaths": 100, "budget": 0})
    text = section(str(results), str(tmp_path))
    assert "| Uniformly random actions (`random`) | — | 9/100 |" in text
    # both learned rows: 150 steps, 99 deaths in 100 episodes
    assert (
        "Survival: the learned agents' episodes last 150 steps on average and end in death in 99% of them; "
        "uniformly random actions last 155 steps and die in 100/100." in text
    )
    write({**fake_record("forger", 0, {"collect_wood": 20}), "length_mean": 171.6, "deaths": 97})
    assert "episodes last 150 to 172 steps on average and end in death in 97% to 99% of them;" in section(
        str(results), str(tmp_path)
    )
    assert load_benchmark_script("report").crafter_section(str(tmp_path / "empty"), str(tmp_path)) == ""


def test_report_has_a_section_per_crafter_plan_folder(tmp_path):
    pytest.importorskip("matplotlib")
    report = load_benchmark_script("report")
    results = tmp_path / "results"
    (results / "paper").mkdir(parents=True)
    assert report.default_crafter_results(str(results / "paper")) == []
    floored = CrafterSettings(demo_ratio_floor=0.1)
    for folder in ("crafter-smoke", "crafter-imitation12k", "crafter", "crafter-200k"):
        settings = floored if folder == "crafter-200k" else STANDARD_SETTINGS
        spec = CrafterRunSpec("crafter", "main", "forger", 0, settings)
        path = run_path(str(results / folder), spec)
        os.makedirs(os.path.dirname(path))
        with open(path, "w") as file:
            json.dump({**fake_record("forger", 0, {"collect_wood": 20}), "spec": spec.to_dict()}, file)
    hierarchy = CrafterRunSpec("crafter", "main", "hier-extract", 0, floored)
    os.makedirs(os.path.dirname(run_path(str(results / "crafter-200k"), hierarchy)))
    with open(run_path(str(results / "crafter-200k"), hierarchy), "w") as file:
        json.dump({**fake_record("hier-extract", 0, {"collect_wood": 40}), "spec": hierarchy.to_dict()}, file)
    (results / "crafter-notes.txt").write_text("not a folder")
    folders = report.default_crafter_results(str(results / "paper"))
    # the committed plan first, then the other plans by name; never the smoke plan
    assert folders == [str(results / name) for name in ("crafter", "crafter-200k", "crafter-imitation12k")]
    first, other = (report.crafter_section(folder, str(tmp_path)) for folder in folders[::2])
    assert first.startswith("## Crafter: HierarchicalForgER on ObtainDiamond (`benchmarks/crafter_hierarchy.py`)\n")
    assert other.startswith("## Crafter with other settings (`crafter-imitation12k`)\n")
    assert "forgets linearly until episode 30 (sub-episode of a subgoal). All agents" in other
    floored_section = report.crafter_section(folders[1], str(tmp_path))
    assert (
        "until episode 30 (sub-episode of a subgoal), down to a demonstration share of 0.1 that it keeps from then on. "
        "All agents" in floored_section
    )
    # a plan of its own that left DQN out is not waiting for it
    assert "- `hier-extract`: **not decided** (no run of `dqn` in this plan); against `forger`:" in floored_section
    # the other plan ran flat ForgERDQN only: neither the hand-edited chain nor the ablation is its own
    assert "The hand-edited chain" in first and "### Augmentation ablation" in first and "No ablation run yet." in first
    assert "The hand-edited chain" not in other and "Augmentation ablation" not in other
    # a plan with other settings is rerun with its own --set values and folder, not with the committed plan's command
    assert "runs them" in first and "`python benchmarks/crafter_hierarchy.py` runs them" in first
    assert "with this plan's `--set` values, `--methods` of its runs and `--results " in other
    assert other.count("crafter-imitation12k`") >= 2
    # the committed plan misses every other run; the other plan only the seed 1 of the one method it ran
    assert "**Missing runs** (19 of the plan)" in first
    assert "**Missing runs** (1 of the plan): `main/forger/seed1`." in other
