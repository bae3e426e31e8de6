"""HierarchicalForgER.save / load: what a hierarchy.json may name, interrupted and concurrent saves."""

import json
import os
import pathlib
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
import threading
from typing import Any, Callable, Dict, List

import numpy as np
import pytest
import torch as th
from test_hierarchical_forger import demos, small_hier  # noqa: F401 (demos is a fixture)

from sb3_forger import ForgERDQN
from sb3_forger.demonstrations import save_demonstrations_npz
from sb3_forger.hierarchy import SubgoalChain
from sb3_forger.hierarchy.hierarchical_forger import HierarchicalForgER

REPO = pathlib.Path(__file__).resolve().parents[1]
fcntl = pytest.importorskip("fcntl")  # tells a running save's temporary folder from a killed one's
ZEN = "Beautiful is better than ugly"  # the first line the `this` module prints when it is imported


class OwnForgER(ForgERDQN):
    """A model class outside the trusted packages (this test module): loadable only through trusted_classes."""


@pytest.fixture(scope="module")
def saved(tmp_path_factory, demos) -> pathlib.Path:  # noqa: F811 (the imported fixture)
    """A hierarchy saved with its replay buffers (never modified: tests tamper with copies)."""
    folder = tmp_path_factory.mktemp("saved") / "hier"
    small_hier(demonstrations=demos).save(folder, include_replay_buffers=True)
    return folder


@pytest.fixture
def copy(saved, tmp_path) -> pathlib.Path:
    folder = tmp_path / "hier"
    shutil.copytree(saved, folder)
    return folder


def edit_meta(folder: pathlib.Path, edit: Callable[[Dict[str, Any]], None]) -> None:
    meta_path = folder / "hierarchy.json"
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    edit(meta)
    meta_path.write_text(json.dumps(meta), encoding="utf-8")


def run_python(script: str, *args: str) -> str:
    result = subprocess.run(
        [sys.executable, "-c", script, *args], cwd=REPO, capture_output=True, text=True, timeout=300, check=False
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def params_of(hier: HierarchicalForgER) -> List[th.Tensor]:
    return [p for model in hier.models for p in model.policy.parameters()]


def params(hier: HierarchicalForgER) -> List[np.ndarray]:
    return [p.detach().cpu().numpy().copy() for p in params_of(hier)]


# ---------------------------------------------------------------------------------------------------------------
# Paths in hierarchy.json
# ---------------------------------------------------------------------------------------------------------------


class Touch:
    """Unpickling it creates the file ``path``: proof that a pickle was loaded."""

    def __init__(self, path: pathlib.Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> Any:
        return (open, (self.path, "w"))


def test_an_absolute_replay_buffer_path_outside_the_folder_is_not_unpickled(copy, tmp_path):
    marker = tmp_path / "unpickled"
    outside = tmp_path / "elsewhere" / "buffer.pkl"
    outside.parent.mkdir()
    with open(outside, "wb") as file:  # a pickle file, as save_replay_buffer writes them
        pickle.dump(Touch(marker), file)
    edit_meta(copy, lambda meta: meta["subgoals"][1].update(replay_buffer=str(outside)))
    with pytest.raises(ValueError, match=r"subgoals\[1\]\.replay_buffer=.*buffer\.pkl.* is an absolute path"):
        HierarchicalForgER.load(copy)
    assert not marker.exists()


def outside_link(folder: pathlib.Path, name: str) -> str:
    target = folder.parent / "elsewhere" / name
    target.parent.mkdir(exist_ok=True)
    shutil.copy(folder / name, target)
    (folder / "link").symlink_to(target)
    return "link"


CASES: Dict[str, Any] = {
    # key, how the entry is changed (folder -> new value), what the error says
    "replay buffer ../": (("subgoals", 0, "replay_buffer"), lambda f: "../elsewhere/subgoal_0_replay_buffer.pkl", "outside"),
    "replay buffer sub/../../": (("subgoals", 0, "replay_buffer"), lambda f: "a/../../x.pkl", "outside"),
    "replay buffer link out": (
        ("subgoals", 0, "replay_buffer"),
        lambda f: outside_link(f, "subgoal_0_replay_buffer.pkl"),
        "outside",
    ),
    "model zip ../": (("subgoals", 1, "file"), lambda f: "../elsewhere/subgoal_1.zip", "outside"),
    "model zip absolute, even inside": (("subgoals", 0, "file"), lambda f: str(f.resolve() / "subgoal_0.zip"), "absolute"),
    "model zip link out": (("subgoals", 0, "file"), lambda f: outside_link(f, "subgoal_0.zip"), "outside"),
    "model zip missing": (("subgoals", 0, "file"), lambda f: "subgoal_7.zip", "not a file"),
    "demonstrations ../": (("demonstrations",), lambda f: "../elsewhere/demonstrations.npz", "outside"),
    "not a string": (("subgoals", 0, "file"), lambda f: ["subgoal_0.zip"], "must be the name of a file"),
}


@pytest.mark.parametrize("case", CASES.values(), ids=list(CASES))
def test_load_refuses_files_outside_the_folder_before_loading_anything(copy, monkeypatch, case):
    keys, value_of, message = case
    shutil.copytree(copy, copy.parent / "elsewhere")  # every file the entries name exists outside the folder
    value = value_of(copy)

    def edit(meta: Dict[str, Any]) -> None:
        entry = meta
        for key in keys[:-1]:
            entry = entry[key]
        entry[keys[-1]] = value

    edit_meta(copy, edit)

    def no_load(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("a model was loaded before hierarchy.json was checked")

    monkeypatch.setattr(ForgERDQN, "load", no_load)
    key = ".".join(str(k) if isinstance(k, str) else f"[{k}]" for k in keys).replace(".[", "[")
    with pytest.raises(ValueError, match=rf"{re.escape(key)}=.*{message}") as info:
        HierarchicalForgER.load(copy)
    assert repr(value) in str(info.value)


def test_a_chain_file_linked_out_of_the_folder_is_refused(copy, tmp_path):
    other = tmp_path / "other_chain.json"
    SubgoalChain.load(copy / "chain.json").save(other)
    (copy / "chain.json").unlink()
    (copy / "chain.json").symlink_to(other)
    with pytest.raises(ValueError, match="the chain file='chain.json' resolves to .*other_chain.json, outside the folder"):
        HierarchicalForgER.load(copy)


def test_the_folder_itself_may_be_a_link(saved, tmp_path):
    link = tmp_path / "link_to_hier"
    link.symlink_to(saved)
    assert len(HierarchicalForgER.load(link).models) == 2


def test_demonstrations_given_as_a_path_are_read_only_when_allowed(tmp_path, demos):  # noqa: F811
    source = tmp_path / "demos.npz"
    save_demonstrations_npz(demos, source)
    small_hier(demonstrations=source).save(tmp_path / "hier")
    with pytest.raises(ValueError, match=r"demonstrations=.*demos\.npz' is outside the folder.*allow_external_demonstrations"):
        HierarchicalForgER.load(tmp_path / "hier")
    loaded = HierarchicalForgER.load(tmp_path / "hier", allow_external_demonstrations=True)
    assert loaded.demonstrations == str(source)
    assert sum(len(s) for s in loaded.subgoal_demonstrations[0]) > 0


# ---------------------------------------------------------------------------------------------------------------
# Classes in hierarchy.json
# ---------------------------------------------------------------------------------------------------------------

LOAD_EACH = """
import contextlib, io, json, sys
from sb3_forger.hierarchy import HierarchicalForgER

results = []
for folder in sys.argv[1:]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            HierarchicalForgER.load(folder)
            error = None
        except Exception as err:
            error = f"{type(err).__name__}: {err}"
    results.append({"error": error, "stdout": out.getvalue()})
print(json.dumps({"results": results, "imported": "this" in sys.modules}))
"""


def test_a_class_outside_the_trusted_packages_is_refused_without_importing_it(saved, tmp_path):
    edits = {
        "settings.model_class": lambda meta: meta["settings"].update(model_class="this:x"),
        "settings.policy": lambda meta: meta["settings"].update(policy="this:x"),
        "subgoals[1].class": lambda meta: meta["subgoals"][1].update({"class": "this:x"}),
    }
    folders = []
    for i, edit in enumerate(edits.values()):
        folder = tmp_path / f"hier{i}"
        shutil.copytree(saved, folder)
        edit_meta(folder, edit)
        folders.append(str(folder))
    report = json.loads(run_python(LOAD_EACH, *folders).strip().splitlines()[-1])
    assert report["imported"] is False
    for key, result in zip(edits, report["results"]):
        assert result["error"] is not None and result["error"].startswith("ValueError: "), result
        assert f"{key}='this:x' is not a class of stable_baselines3, sb3_contrib, sb3_forger" in result["error"]
        assert ZEN not in result["stdout"]


@pytest.mark.parametrize(
    "name, message",
    [
        ("sb3_forger.hierarchy.hierarchical_forger:os", "is <module 'os'"),  # a trusted module's attribute, not a class
        ("stable_baselines3.common.policies:BasePolicy", "not a subclass of stable_baselines3.common.off_policy_algorithm"),
        ("stable_baselines3.dqn:NoSuchClass", "cannot be imported"),
        ("stable_baselines3", "is not a class of"),  # no ':'
        ("stable_baselines3_evil:DQN", "is not a class of"),  # a package whose name only starts like a trusted one
        ("sb3_forger.x;y:DQN", "is not a class of"),
    ],
)
def test_a_model_class_must_be_an_off_policy_algorithm(copy, name, message):
    edit_meta(copy, lambda meta: meta["subgoals"][0].update({"class": name}))
    with pytest.raises(ValueError, match=r"subgoals\[0\]\.class=") as info:
        HierarchicalForgER.load(copy)
    assert message in str(info.value)


def test_own_classes_load_through_trusted_classes(tmp_path):
    hier = small_hier(subgoal_kwargs={1: {"model_class": OwnForgER}})
    hier.save(tmp_path / "hier")
    with pytest.raises(ValueError, match=r"subgoals\[1\]\.class='test_hierarchy_io:OwnForgER' is not a class of"):
        HierarchicalForgER.load(tmp_path / "hier")
    loaded = HierarchicalForgER.load(tmp_path / "hier", trusted_classes=[OwnForgER])
    assert [type(model) for model in loaded.models] == [ForgERDQN, OwnForgER]
    for expected, actual in zip(params(hier), params(loaded)):
        np.testing.assert_array_equal(actual, expected)
    with pytest.raises(ValueError, match="trusted_classes holds 'OwnForgER', which is not a class"):
        HierarchicalForgER.load(tmp_path / "hier", trusted_classes=["OwnForgER"])  # type: ignore[list-item]


# ---------------------------------------------------------------------------------------------------------------
# Interrupted and concurrent saves
# ---------------------------------------------------------------------------------------------------------------

KILLED_SAVE = """
import os, sys
from sb3_forger.hierarchy import HierarchicalForgER, SubgoalChain

hier = HierarchicalForgER.load(sys.argv[1])
SubgoalChain.save = lambda self, path: os._exit(3)  # killed after the subgoal models are written
hier.save(sys.argv[1])
"""


def test_the_next_save_removes_what_interrupted_saves_to_the_same_folder_left(tmp_path, demos):  # noqa: F811
    folder = tmp_path / "hier"
    hier = small_hier(demonstrations=demos)
    hier.save(folder)
    result = subprocess.run([sys.executable, "-c", KILLED_SAVE, str(folder)], cwd=REPO, timeout=300, check=False)
    assert result.returncode == 3
    (killed,) = [name for name in os.listdir(tmp_path) if name.endswith(".partial")]
    assert killed.startswith(".hier.") and "subgoal_1.zip" in os.listdir(tmp_path / killed)
    # a backup left by a save killed between its two renames
    (tmp_path / ".hier.old-0123abcd").mkdir()
    (tmp_path / ".hier.old-0123abcd" / "subgoal_0.zip").write_bytes(b"x" * 1000)
    # a save of the same folder still running (it holds its temporary folder's lock)
    running = tempfile.mkdtemp(prefix=".hier.", suffix=".partial", dir=tmp_path)
    running_fd = os.open(running, os.O_RDONLY)
    fcntl.flock(running_fd, fcntl.LOCK_EX)
    # not leftovers of this folder's saves
    outside = tmp_path.parent / f"{tmp_path.name}_outside"
    outside.mkdir()
    (outside / "keep").write_text("keep")
    keep_dirs = [
        ".hier2.abcd1234.partial",
        ".other.old-0123abcd",
        ".hier.abcd1234.partial.keep",
        ".hier.x.y.partial",
        "hier_old",
    ]
    for name in keep_dirs:
        (tmp_path / name).mkdir()
    # a backup of a replaced target may be a file (folder_written_atomically replaces files too): a leftover as well
    (tmp_path / ".hier.old-feedbeef").write_text("a file")
    (tmp_path / ".hier.link0000.partial").symlink_to(outside)
    try:
        hier.save(folder)
        expected = sorted(["hier", os.path.basename(running), ".hier.link0000.partial", *keep_dirs])
        assert sorted(os.listdir(tmp_path)) == expected
        assert (outside / "keep").read_text() == "keep"
    finally:
        os.close(running_fd)
    hier.save(folder)  # the running save has ended without cleaning up: now its folder is a leftover too
    assert sorted(os.listdir(tmp_path)) == sorted(["hier", ".hier.link0000.partial", *keep_dirs])
    loaded = HierarchicalForgER.load(folder)
    for expected_params, actual in zip(params(hier), params(loaded)):
        np.testing.assert_array_equal(actual, expected_params)


def test_concurrent_saves_to_one_folder_all_succeed_and_one_of_them_loads(tmp_path, monkeypatch):
    folder = tmp_path / "hier"
    hiers = [small_hier(), small_hier()]
    with th.no_grad():  # two hierarchies that differ in every weight
        for p in params_of(hiers[1]):
            p.add_(1.0)
    assert not np.array_equal(params(hiers[0])[0], params(hiers[1])[0])
    rename = os.rename

    def slow_rename(src: Any, dst: Any) -> None:
        # a slow file system: the other saves run while a rename is under way
        threading.Event().wait(0.05)
        rename(src, dst)

    monkeypatch.setattr(os, "rename", slow_rename)
    start = threading.Barrier(4)
    errors: List[BaseException] = []

    def save(hier: HierarchicalForgER) -> None:
        start.wait()
        try:
            hier.save(folder)
        except BaseException as err:  # noqa: B036 (reported by the assertion below)
            errors.append(err)

    threads = [threading.Thread(target=save, args=(hiers[i % 2],)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    assert errors == []
    assert os.listdir(tmp_path) == ["hier"]
    loaded = params(HierarchicalForgER.load(folder))
    matches = [all(np.array_equal(a, b) for a, b in zip(loaded, params(hier))) for hier in hiers]
    assert sorted(matches) == [False, True]  # every model of the folder comes from the same save


def test_a_failed_save_leaves_the_previous_folder_as_it_was(tmp_path, monkeypatch):
    folder = tmp_path / "hier"
    hier = small_hier()
    hier.save(folder)
    before = {name: (folder / name).read_bytes() for name in os.listdir(folder)}

    def fail(self: SubgoalChain, path: Any) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(SubgoalChain, "save", fail)
    with pytest.raises(OSError, match="disk full"):
        hier.save(folder)
    assert os.listdir(tmp_path) == ["hier"]
    assert {name: (folder / name).read_bytes() for name in os.listdir(folder)} == before


def test_a_save_whose_last_rename_fails_puts_the_previous_folder_back(tmp_path, monkeypatch):
    folder = tmp_path / "hier"
    hier = small_hier()
    hier.save(folder)
    before = {name: (folder / name).read_bytes() for name in os.listdir(folder)}
    rename = os.rename

    def failing_rename(src: Any, dst: Any) -> None:
        if os.fspath(src).endswith(".partial"):  # the new folder cannot be moved into place
            raise OSError("read-only file system")
        rename(src, dst)

    monkeypatch.setattr(os, "rename", failing_rename)
    with pytest.raises(OSError, match="read-only file system"):
        hier.save(folder)
    assert os.listdir(tmp_path) == ["hier"]
    assert {name: (folder / name).read_bytes() for name in os.listdir(folder)} == before
