"""benchmarks/imitation_agreement.py: the agreement measure, BC, and the grid measurement's resumption."""

import numpy as np
import pytest
from benchmark_scripts import load_benchmark_script
from gymnasium.spaces import Discrete

from sb3_forger.demonstrations import Episode

script = load_benchmark_script("imitation_agreement")


def test_agreement_counts_the_steps_whose_action_the_policy_takes():
    episodes = [
        Episode(np.arange(4, dtype=np.float32)[:, None], np.array([0, 1, 1]), np.zeros(3, np.float32), True),
        Episode(np.arange(3, dtype=np.float32)[:, None], np.array([1, 0]), np.zeros(2, np.float32), True),
    ]
    # the policy takes action 1 everywhere: 3 of the 5 demonstrated actions are 1
    assert script.agreement(lambda obs: np.ones(len(obs), int), episodes) == 3 / 5


def test_bc_learns_a_rule_it_can_represent():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(401, 2)).astype(np.float32)
    acts = (obs[:-1, 0] > 0).astype(int)  # the sign of the first feature
    episode = Episode(obs, acts, np.zeros(400, np.float32), True)
    predict = script.train_bc([episode], 2, 500, seed=0, net_arch=[16], learning_rate=1e-2, batch_size=64)
    assert script.agreement(predict, [episode]) > 0.95


def test_the_grid_measurement_skips_what_its_file_already_holds(monkeypatch):
    monkeypatch.setattr(script, "grid_datasets", lambda: [("CartPole-v1", "cartpole-low")])
    done = [
        {"dataset": "cartpole-low", "seed": 0, "method": "bc"},
        {"dataset": "cartpole-low", "seed": 0, "method": "forger:margin_temperature=0.1"},  # today's defaults
    ]
    recorded = []
    # nothing left to measure: no dataset is recorded or loaded, nothing trained
    script.measure_grid([0], recorded.append, done=done)
    assert recorded == []


def test_the_grid_measurement_measures_only_the_datasets_asked_for(monkeypatch):
    monkeypatch.setattr(script, "grid_datasets", lambda: [("CartPole-v1", "cartpole-high"), ("CartPole-v1", "cartpole-low")])
    done = [
        {"dataset": "cartpole-low", "seed": 0, "method": "bc"},
        {"dataset": "cartpole-low", "seed": 0, "method": "forger:margin_temperature=0.1"},
    ]
    recorded = []
    # cartpole-high has nothing in the file, but it is not asked for: nothing is trained
    script.measure_grid([0], recorded.append, done=done, datasets=["cartpole-low"])
    assert recorded == []


def test_the_grid_measurement_refuses_a_dataset_outside_the_grid_before_any_work(monkeypatch):
    monkeypatch.setattr(script, "grid_datasets", lambda: [("CartPole-v1", "cartpole-low")])
    with pytest.raises(ValueError, match="Not datasets of the grid: lunarlander-lo.*choose from cartpole-low"):
        script.measure_grid([0], [].append, datasets=["lunarlander-lo"])


def test_overrides_are_read_as_json_or_text_and_a_bad_pair_is_named():
    assert script.parse_overrides(["lambda_margin=5", "margin=0.8", "margin_normalization=demo", "x=null"]) == {
        "lambda_margin": 5,
        "margin": 0.8,
        "margin_normalization": "demo",
        "x": None,
    }
    with pytest.raises(ValueError, match="KEY=VALUE.*'lambda_margin'"):
        script.parse_overrides(["lambda_margin"])


def test_a_variant_reaches_the_model_is_labelled_by_its_settings_and_reuses_the_bc_run(monkeypatch):
    import harness.methods

    import sb3_forger.datasets
    import sb3_forger.demonstrations

    episode = Episode(obs=np.zeros((3, 2), dtype=np.float32), acts=np.array([1, 1]), rews=np.zeros(2), terminated=True)
    monkeypatch.setattr(script, "grid_datasets", lambda: [("CartPole-v1", "cartpole-low")])
    read_yamls = []

    def forger_hyperparams(env, learner):
        read_yamls.append(learner)
        return {"pretrain_steps": 7, "learning_rate": 1e-3, "batch_size": 4, "gamma": 0.9}

    monkeypatch.setattr(harness.methods, "forger_hyperparams", forger_hyperparams)
    monkeypatch.setattr(harness.methods, "make_env_fn", lambda env: lambda: type("Env", (), {"action_space": Discrete(2)})())
    monkeypatch.setattr(sb3_forger.datasets, "ensure_dataset", lambda name: name)
    monkeypatch.setattr(sb3_forger.demonstrations, "load_demonstrations", lambda path: [episode])
    monkeypatch.setattr(script, "train_bc", lambda *args: pytest.fail("BC of seed 0 is in the file already"))
    built = []

    class FakeForgER:
        effective_reward_scale = 0.5

        # the defaults a method name records (those of LOSS_SETTINGS_WHEN_SET), as in ForgERDQN and ForgERQRDQN
        def __init__(self, margin_temperature=0.1, margin_per_quantile=True, **kwargs):
            built.append(kwargs)

        def pretrain(self, steps):
            assert steps == 7

        def predict(self, batch, deterministic):
            return np.ones(len(batch), dtype=int), None

    monkeypatch.setattr(harness.methods, "learner_class", lambda learner: FakeForgER)
    done = [
        {"dataset": "cartpole-low", "seed": 0, "method": "bc"},
        {"dataset": "cartpole-low", "seed": 0, "method": "forger:margin_temperature=0.1"},
        {"dataset": "cartpole-low", "seed": 1, "method": "bc"},
        {"dataset": "cartpole-low", "seed": 1, "method": "forger:margin_temperature=0.0"},  # the earlier default
    ]
    recorded = []
    script.measure_grid([0], recorded.append, done=done, overrides={"lambda_margin": 5.0, "margin": 0.8})
    assert [(run["method"], run["agreement"]) for run in recorded] == [
        ("forger:lambda_margin=5.0,margin=0.8,margin_temperature=0.1", 1.0)
    ]
    assert built[0]["lambda_margin"] == 5.0 and built[0]["margin"] == 0.8 and built[0]["gamma"] == 0.9
    # a run of the hard max, the default before loss version 3, is not taken for one of today's defaults
    script.measure_grid([1], recorded.append, done=done)
    assert [run["method"] for run in recorded[1:]] == ["forger:margin_temperature=0.1"] and "margin_temperature" not in built[
        1
    ]
    # ForgERQRDQN's runs have their own method, which also names the per-quantile margin (its default changed too)
    script.measure_grid([0], recorded.append, done=done, learner="qrdqn")
    assert [run["method"] for run in recorded[2:]] == ["forger-qrdqn:margin_per_quantile=True,margin_temperature=0.1"]
    assert read_yamls == ["dqn", "dqn", "qrdqn"]


@pytest.mark.parametrize(
    "flags", [["--learner", "qrdqn"], ["--forger-set", "lambda_margin=5"], ["--datasets", "cartpole-low"]]
)
def test_grid_flags_without_grid_datasets_are_refused_before_any_work(flags, capsys):
    with pytest.raises(SystemExit):
        script.main(flags)
    assert f"{flags[0]}: only with --grid-datasets (add it, or leave them out)" in capsys.readouterr().err
