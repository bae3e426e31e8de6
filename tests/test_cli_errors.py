"""The ``sb3-forger`` command's errors: one line on stderr and exit status 2 for unreadable inputs and unwritable
outputs, never a traceback, and nothing written."""

import json
import os

import numpy as np
import pytest

from sb3_forger.datasets.cli import main
from sb3_forger.demonstrations import Episode, save_demonstrations_npz


def _one_line_error(capsys, command: str) -> str:
    """The single stderr line of a failed run (its message part), checking there is no traceback."""
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"sb3-forger {command}: error: ") and "Traceback" not in captured.err
    return lines[0][len(f"sb3-forger {command}: error: ") :]


def _dataset(path) -> None:
    episodes = [
        Episode(obs=np.zeros((3, 2), np.float32), acts=np.array([0, 1]), rews=np.array([1.0, 2.0]), terminated=True),
        Episode(obs=np.zeros((2, 2), np.float32), acts=np.array([1]), rews=np.array([-1.0]), terminated=False),
    ]
    save_demonstrations_npz(episodes, path)


class WritesMarker:
    """Unpickling or jsonpickle-decoding this calls open(path, "w"): the marker file appears if the payload ran."""

    def __init__(self, path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_unwritable_out_fails_before_collecting(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = blocker / "sub" / "ds"
    argv = ["collect-demos", "--env", "CartPole-v1", "--episodes", "1", "--out", str(out), "--format", "npz", "--no-progress"]
    assert main(argv) == 2
    message = _one_line_error(capsys, "collect-demos")
    assert message == f"--out {out}: cannot write there, {blocker} is a file, not a folder"
    assert sorted(os.listdir(tmp_path)) == ["a_file"]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root may write into any folder")
def test_read_only_out_folder_fails_before_collecting(tmp_path, capsys):
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        argv = ["collect-demos", "--env", "CartPole-v1", "--episodes", "1", "--out", str(folder / "ds"), "--format", "npz"]
        assert main(argv) == 2
        assert _one_line_error(capsys, "collect-demos").endswith(f"the folder {folder} is not writable")
        assert os.listdir(folder) == []
    finally:
        folder.chmod(0o700)


def test_write_failure_while_working_is_one_line(tmp_path, capsys, monkeypatch):
    import sb3_forger.datasets.tiers as tiers

    def refused(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(tmp_path / "ds.npz"))

    monkeypatch.setattr(tiers, "write_dataset", refused)
    argv = ["collect-demos", "--env", "CartPole-v1", "--episodes", "1", "--out", str(tmp_path / "ds"), "--format", "npz"]
    assert main([*argv, "--no-progress"]) == 2
    assert _one_line_error(capsys, "collect-demos") == f"[Errno 13] Permission denied: '{tmp_path / 'ds.npz'}'"


def test_expert_that_is_not_a_model_zip(tmp_path, capsys):
    argv = ["collect-demos", "--env", "CartPole-v1", "--episodes", "1", "--out", str(tmp_path / "ds"), "--expert"]
    assert main([*argv, str(tmp_path / "missing.zip")]) == 2
    assert "missing.zip: no such file" in _one_line_error(capsys, "collect-demos")
    broken = tmp_path / "broken.zip"
    broken.write_bytes(b"PK\x03\x04 cut short")
    assert main([*argv, str(broken)]) == 2
    assert _one_line_error(capsys, "collect-demos") == f"--expert {broken}: not a zip file (truncated or not a saved " + (
        "Stable-Baselines3 model)"
    )
    assert not os.path.exists(tmp_path / "ds.npz")


def test_unwritable_plot_fails_before_reading(tmp_path, capsys):
    _dataset(tmp_path / "d.npz")
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["inspect-demos", str(tmp_path / "d.npz"), "--plot", str(blocker / "hist.png")]) == 2
    assert (
        _one_line_error(capsys, "inspect-demos")
        == f"--plot {blocker / 'hist.png'}: cannot write there, {blocker} is a file, not a folder"
    )
    assert main(["inspect-demos", str(tmp_path / "d.npz"), "--plot", str(tmp_path)]) == 2
    assert "is a folder, expected a file name" in _one_line_error(capsys, "inspect-demos")


def test_plot_write_failure_is_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("matplotlib")
    import matplotlib.figure

    _dataset(tmp_path / "d.npz")

    def refused(self, path, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", refused)
    plot = tmp_path / "hist.png"
    assert main(["inspect-demos", str(tmp_path / "d.npz"), "--plot", str(plot)]) == 2
    assert _one_line_error(capsys, "inspect-demos") == f"[Errno 13] Permission denied: '{plot}'"


def test_broken_input_files_are_named(tmp_path, capsys):
    _dataset(tmp_path / "good.npz")
    data = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    assert main(["inspect-demos", str(tmp_path / "cut.npz")]) == 2
    message = _one_line_error(capsys, "inspect-demos")
    assert message.startswith(f"{tmp_path / 'cut.npz'}: ") and "truncated or corrupt" in message

    np.savez(tmp_path / "no_acts.npz", format=np.array("sb3_forger.demonstrations.npz/1"), lengths=np.array([1]))
    assert main(["inspect-demos", str(tmp_path / "no_acts.npz")]) == 2
    assert "missing entries 'obs', 'acts', 'rews', 'terminated'" in _one_line_error(capsys, "inspect-demos")

    (tmp_path / "good.json").write_text("{broken")
    assert main(["inspect-demos", str(tmp_path / "good.npz")]) == 2
    assert _one_line_error(capsys, "inspect-demos").startswith(f"{tmp_path / 'good.json'}: bad metadata JSON (")
    (tmp_path / "good.json").write_text(json.dumps({"episode_returns": ["high"]}))
    assert main(["inspect-demos", str(tmp_path / "good.npz")]) == 2
    assert "good.json: bad metadata, episode_returns is not a list of numbers" in _one_line_error(capsys, "inspect-demos")
    (tmp_path / "good.json").write_text(json.dumps([1, 2]))
    assert main(["inspect-demos", str(tmp_path / "good.npz")]) == 2
    assert "expected a JSON object, got a list" in _one_line_error(capsys, "inspect-demos")

    assert main(["inspect-demos", str(tmp_path / "nothing_here")]) == 2
    assert "nothing_here: no such dataset" in _one_line_error(capsys, "inspect-demos")


def test_inspect_without_metadata_reads_the_returns(tmp_path, capsys):
    _dataset(tmp_path / "d.npz")
    assert main(["inspect-demos", str(tmp_path / "d.npz"), "--bins", "2"]) == 0
    printed = capsys.readouterr().out
    assert "(no metadata file)" in printed and "return histogram (2 episodes, mean 1.0, min -1.0, max 3.0)" in printed


def test_inspect_refuses_pickle_payloads_without_running_them(tmp_path, capsys):
    marker = tmp_path / "payload_ran"
    infos = np.empty(2, dtype=object)
    infos[:] = [{}, WritesMarker(marker)]
    evil = tmp_path / "evil.npz"
    np.savez(evil, obs=np.zeros((3, 1)), acts=np.zeros(2), infos=infos, terminal=np.array([True]), rews=np.zeros(2),
             indices=np.array([], np.int64))  # fmt: skip
    assert main(["inspect-demos", str(evil)]) == 2
    message = _one_line_error(capsys, "inspect-demos")
    assert message.startswith(f"{evil}: entry 'infos' is an object array") and "trust_pickle=True" in message
    assert not marker.exists()


@pytest.mark.imitation
def test_inspect_refuses_jsonpickle_infos_without_running_them(tmp_path, capsys):
    serialize = pytest.importorskip("imitation.data.serialize")
    types = pytest.importorskip("imitation.data.types")
    marker = tmp_path / "payload_ran"
    trajectory = types.TrajectoryWithRew(
        obs=np.zeros((3, 1)),
        acts=np.zeros(2, np.int64),
        infos=np.array([{}, {"x": WritesMarker(marker)}]),
        terminal=True,
        rews=np.zeros(2, np.float32),
    )
    folder = tmp_path / "evil_dataset"
    serialize.save(folder, [trajectory])
    capsys.readouterr()  # HuggingFace's progress bars
    assert main(["inspect-demos", str(folder)]) == 2
    message = _one_line_error(capsys, "inspect-demos")
    assert message.startswith(
        f"{folder}: infos of episode 0, step 1 hold a jsonpickle-encoded object (key 'py/function' at info['x'])"
    )
    assert not marker.exists()
