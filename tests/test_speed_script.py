"""benchmarks/speed.py runs end to end in quick mode (with the optional --qrdqn section) and writes a complete,
self-consistent JSON report."""

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict, List

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_forger.forger import PrioritizedTransitionStore

# the benchmark steps LunarLander and compares against cpprb
pytest.importorskip("Box2D")
pytest.importorskip("cpprb")

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "speed.py"

GRADIENT_KEYS = ["sb3_dqn_ms_per_step", "forger_ms_per_step", "ratio", "target"]
QRDQN_KEYS = ["sb3_qrdqn_ms_per_step", "forger_qrdqn_ms_per_step", "ratio"]
QRDQN_MODELS = ["forger_qrdqn", "sb3_qrdqn"]
FORGER_PHASES = ["sample", "loss_forward", "backward_step", "priority_update", "sum_of_phases"]
DQN_PHASES = ["sample", "loss_forward", "backward_step", "sum_of_phases"]
PER_NAMES = ["sum_tree", "store", "forger_buffer", "cpprb"]
MEMORY_ENTRIES = ["forger_store", "sb3_replay_buffer_optimize_false", "sb3_replay_buffer_optimize_true"]
MEMORY_KEYS = ["total_bytes", "stored_transitions", "bytes_per_transition", "ratio_to_observation"]


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Dict[str, Any]:
    out = tmp_path_factory.mktemp("speed") / "speed.json"
    completed = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--qrdqn", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert completed.returncode == 0, completed.stdout[-3000:] + completed.stderr[-3000:]
    assert "ratio ForgER/DQN" in completed.stdout  # the readable table was printed
    assert "ratio ForgERQRDQN/QRDQN" in completed.stdout
    return json.loads(out.read_text())


def positive_finite(section: Dict[str, Any], keys: List[str], where: str) -> None:
    for key in keys:
        assert key in section, f"{where}: missing {key}"
        value = section[key]
        assert isinstance(value, (int, float)) and not isinstance(value, bool), f"{where}.{key} = {value!r}"
        assert math.isfinite(value) and value > 0, f"{where}.{key} = {value!r}"


@pytest.mark.slow
def test_machine_info(report: Dict[str, Any]) -> None:
    machine = report["machine"]
    assert machine["quick"] is True
    assert machine["torch_threads"] == 1
    assert "--quick" in machine["command"]
    positive_finite(machine, ["cpu_count"], "machine")
    for package in ("torch", "numpy", "stable_baselines3", "sb3_contrib", "cpprb"):
        assert machine["versions"][package] not in ("", "not installed")
    assert machine["date"]
    positive_finite(report, ["elapsed_s"], "report")


@pytest.mark.slow
def test_gradient_step_figures(report: Dict[str, Any]) -> None:
    grad = report["gradient_step"]
    positive_finite(grad, GRADIENT_KEYS, "gradient_step")
    assert isinstance(grad["target_met"], bool)
    assert grad["target_met"] == (grad["ratio"] <= grad["target"])
    positive_finite(grad["profile_ms"]["forger"], FORGER_PHASES, "profile_ms.forger")
    positive_finite(grad["profile_ms"]["sb3_dqn"], DQN_PHASES, "profile_ms.sb3_dqn")
    for name in ("forger", "sb3_dqn"):
        reps = grad["ms_per_step_reps"][name]
        assert len(reps) == report["settings"]["grad_reps"]
        assert all(math.isfinite(value) and value > 0 for value in reps)
    assert grad["setup"]["forger"]["demo_ratio"] == 0.5
    assert grad["setup"]["demo_transitions"] >= report["settings"]["demo_transitions"]
    assert grad["cprofile"]["top_own_time"]


@pytest.mark.slow
def test_qrdqn_gradient_step_figures(report: Dict[str, Any]) -> None:
    qr = report["qrdqn_gradient_step"]
    positive_finite(qr, QRDQN_KEYS, "qrdqn_gradient_step")
    reps = qr["ms_per_step_reps"]
    assert sorted(reps) == sorted(QRDQN_MODELS)
    for name in QRDQN_MODELS:
        assert len(reps[name]) == report["settings"]["grad_reps"]
        assert all(math.isfinite(value) and value > 0 for value in reps[name])
    # the reported ratio is the median of the paired per-repetition ratios, ForgERQRDQN over QRDQN
    paired = [a / b for a, b in zip(reps["forger_qrdqn"], reps["sb3_qrdqn"])]
    assert qr["ratio"] == pytest.approx(statistics.median(paired))
    setup = qr["setup"]
    grad_setup = report["gradient_step"]["setup"]
    assert setup["n_quantiles"] == 170 and setup["net_arch"] == grad_setup["net_arch"] == [256, 256]
    for key in ("env_id", "batch_size", "agent_transitions", "demo_transitions", "buffer_size"):
        assert setup[key] == grad_setup[key], key  # the same env, batch and data as the DQN comparison
    assert setup["forger"]["demo_ratio"] == 0.5 and setup["forger"]["n_step"] == 10
    assert setup["steps_per_rep"] == report["settings"]["qrdqn_steps_per_rep"]
    # both models use QR-DQN's default optimizer, so the ratio does not hide an optimizer difference
    assert qr["optimizers"]["forger_qrdqn"] == qr["optimizers"]["sb3_qrdqn"]


@pytest.mark.slow
def test_prioritized_buffer_figures(report: Dict[str, Any]) -> None:
    per = report["prioritized_buffer"]
    assert per["setup"]["alpha"] == 0.4
    for batch_size in report["settings"]["per_batch_sizes"]:
        entry = per[f"batch_{batch_size}"]
        keys = [f"{name}_ops_per_s" for name in PER_NAMES] + [f"{name}_us_per_op" for name in PER_NAMES]
        keys += [f"{name}_vs_cpprb" for name in PER_NAMES[:-1]]
        positive_finite(entry, keys, f"batch_{batch_size}")
        assert entry["target_met"] == (entry["sum_tree_vs_cpprb"] >= entry["target"])


def independent_store_bytes(store: PrioritizedTransitionStore) -> int:
    """Every ndarray attribute of the store and of its sum tree, plus the arrays inside their dicts and lists."""
    arrays = [*store.observations.values(), *store.final_observations.values(), *store.tree.levels]
    arrays += [value for value in vars(store).values() if isinstance(value, np.ndarray)]
    arrays += [value for value in vars(store.tree).values() if isinstance(value, np.ndarray)]
    return sum(array.nbytes for array in arrays)


@pytest.mark.slow
def test_bytes_per_transition_matches_independent_computation(report: Dict[str, Any]) -> None:
    memory = report["bytes_per_transition"]
    for name in MEMORY_ENTRIES:
        entry = memory[name]
        positive_finite(entry, MEMORY_KEYS, name)
        assert entry["bytes_per_transition"] == pytest.approx(entry["total_bytes"] / entry["stored_transitions"])
        assert entry["ratio_to_observation"] == pytest.approx(entry["bytes_per_transition"] / 12288)
        assert sum(entry["arrays"].values()) == entry["total_bytes"]

    setup = memory["setup"]
    shape = tuple(setup["obs_shape"])
    assert shape == (64, 64, 3) and setup["obs_bytes"] == 12288
    store = PrioritizedTransitionStore(setup["capacity"], 1, spaces.Box(0, 255, shape, np.uint8), n_step=10)
    frame = {"obs": np.zeros((1, *shape), dtype=np.uint8)}
    for step in range(setup["transitions_added"]):
        episode_end = (step + 1) % setup["episode_length"] == 0
        store.add(frame, frame, np.zeros(1), np.zeros(1), np.zeros(1, bool), np.array([episode_end]))
    ours = memory["forger_store"]
    assert store.num_transitions() == ours["stored_transitions"]
    assert independent_store_bytes(store) == ours["total_bytes"]
    assert ours["bytes_per_transition"] == pytest.approx(independent_store_bytes(store) / store.num_transitions())
    assert store.final_observations["obs"].nbytes > 0  # episode ends kept their final observations
    del store

    sb3 = ReplayBuffer(setup["capacity"], spaces.Box(0, 255, shape, np.uint8), spaces.Discrete(4), device="cpu")
    sb3_bytes = sum(
        array.nbytes for array in (sb3.observations, sb3.next_observations, sb3.actions, sb3.rewards, sb3.dones, sb3.timeouts)
    )
    assert memory["sb3_replay_buffer_optimize_false"]["total_bytes"] == sb3_bytes
    assert memory["sb3_replay_buffer_optimize_false"]["stored_transitions"] == setup["capacity"]
