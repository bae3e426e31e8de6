"""
The folder a :class:`~sb3_forger.hierarchy.HierarchicalForgER` is saved to, and what loading one may read and import,
checked before anything is: files named by ``hierarchy.json`` must lie inside the folder, classes must belong to a
trusted package (or be vouched for by the caller), demonstrations kept as an outside path are read only on request.
"""

import dataclasses
import importlib
import json
import os
import pathlib
import re
from typing import Any, Dict, Iterable, List, Mapping, Optional, Tuple, Union

from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_forger.common.type_aliases import PathType
from sb3_forger.demonstrations import save_demonstrations_npz
from sb3_forger.demonstrations.minari import is_minari_source

__all__ = [
    "CHAIN_FILE",
    "DEMOS_FILE",
    "HIERARCHY_FORMAT",
    "META_FILE",
    "SHARED_DEMOS_FILE",
    "TRUSTED_PACKAGES",
    "SavedHierarchy",
    "class_path",
    "file_in_folder",
    "read_saved_hierarchy",
    "save_source",
    "saved_class",
    "saved_source_path",
]

HIERARCHY_FORMAT = "sb3_forger.hierarchical_forger/1"
"""Value of the ``format`` entry of the ``hierarchy.json`` written by :meth:`HierarchicalForgER.save`."""

META_FILE = "hierarchy.json"
CHAIN_FILE = "chain.json"
DEMOS_FILE = "demonstrations.npz"
SHARED_DEMOS_FILE = "shared_demonstrations.npz"


def class_path(cls: type) -> str:
    """How ``hierarchy.json`` names a class: ``"module:QualName"``."""
    return f"{cls.__module__}:{cls.__qualname__}"


# the packages whose classes a hierarchy.json may name: importing a module runs its code, so a name from anywhere else
# is refused before anything is imported (classes of other packages are passed to load(trusted_classes=...))
TRUSTED_PACKAGES = ("stable_baselines3", "sb3_contrib", "sb3_forger")
_DOTTED_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*")


def saved_class(saved: Any, base: type, key: str, meta_path: pathlib.Path, trusted: Mapping[str, type]) -> type:
    """
    The class a ``hierarchy.json`` entry names (``"module:QualName"``): one of ``trusted`` (by that name, without an
    import), or a class of Stable-Baselines3, sb3-contrib or sb3_forger, imported only after its name is checked.

    :param saved: The entry.
    :param base: The class it must subclass (``OffPolicyAlgorithm`` for models, ``BasePolicy`` for policies).
    :param key: What the errors call the entry, e.g. ``"subgoals[0].class"``.
    :param meta_path: The ``hierarchy.json`` file, for the errors.
    :param trusted: ``{"module:QualName": class}`` of the classes the caller vouches for.
    :return: The class.
    """
    if not isinstance(saved, str):
        raise ValueError(f"{meta_path}: {key}={saved!r} must be a class name 'module:QualName'")
    cls: Any = trusted.get(saved)
    if cls is None:
        module_name, sep, qualname = saved.partition(":")
        if not (sep and _DOTTED_NAME.fullmatch(module_name) and _DOTTED_NAME.fullmatch(qualname)) or (
            module_name.split(".")[0] not in TRUSTED_PACKAGES
        ):
            raise ValueError(
                f"{meta_path}: {key}={saved!r} is not a class of {', '.join(TRUSTED_PACKAGES)}, so it is not imported "
                "(importing a module runs its code); if you trust this folder and the class is yours, pass it with "
                "HierarchicalForgER.load(..., trusted_classes=[TheClass])"
            )
        try:
            cls = importlib.import_module(module_name)
            for part in qualname.split("."):
                cls = getattr(cls, part)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"{meta_path}: {key}={saved!r} cannot be imported ({err})") from err
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ValueError(f"{meta_path}: {key}={saved!r} is {cls!r}, not a subclass of {base.__module__}.{base.__qualname__}")
    return cls


def file_in_folder(root: pathlib.Path, saved: Any, key: str, meta_path: pathlib.Path) -> pathlib.Path:
    """
    The file a ``hierarchy.json`` entry names, checked to lie inside the saved folder: a relative path that resolves
    (symbolic links followed) to an existing file under ``root``. Anything else raises a ``ValueError`` naming the entry.

    :param root: The saved folder, resolved.
    :param saved: The entry.
    :param key: What the errors call the entry, e.g. ``"subgoals[0].replay_buffer"``.
    :param meta_path: The ``hierarchy.json`` file, for the errors.
    :return: The resolved path of the file.
    """
    if not isinstance(saved, str) or not saved:
        raise ValueError(f"{meta_path}: {key}={saved!r} must be the name of a file in the folder")
    if os.path.isabs(saved) or pathlib.PurePath(saved).is_absolute():
        raise ValueError(
            f"{meta_path}: {key}={saved!r} is an absolute path: a saved hierarchy names its files relative to its "
            f"folder ({root}), and nothing outside it is read"
        )
    resolved = (root / saved).resolve()
    if not resolved.is_relative_to(root):
        raise ValueError(
            f"{meta_path}: {key}={saved!r} resolves to {resolved}, outside the folder {root}: a saved hierarchy only "
            "reads its own files (no '..', no symbolic links out of the folder)"
        )
    if not resolved.is_file():
        raise ValueError(f"{meta_path}: {key}={saved!r} is not a file in {root} (the folder is incomplete)")
    return resolved


def saved_source_path(
    root: pathlib.Path, saved: Any, key: str, meta_path: pathlib.Path, allow_external: bool
) -> Tuple[Optional[str], bool]:
    """
    Where a demonstration source that :meth:`~sb3_forger.hierarchy.HierarchicalForgER.save` recorded is read from:
    (path, in the folder).

    ``save`` records a file it wrote in the folder by its name, and a source given as a path by that (absolute) path.
    A name is checked with :func:`file_in_folder`; an absolute path is read only with ``allow_external``.

    :param root: The saved folder, resolved.
    :param saved: The ``hierarchy.json`` entry (None: no demonstrations).
    :param key: The entry's key, for the errors.
    :param meta_path: The ``hierarchy.json`` file, for the errors.
    :param allow_external: Read a source outside the folder.
    :return: The path (None without demonstrations) and whether it is a file of the folder.
    """
    if saved is None:
        return None, False
    if isinstance(saved, str) and is_minari_source(saved):
        return saved, False  # a dataset of the local Minari root, read without pickle like any demonstrations
    if not isinstance(saved, str) or not saved:
        raise ValueError(f"{meta_path}: {key}={saved!r} must be None, a file name in the folder or an absolute path")
    if os.path.isabs(saved):
        if not allow_external:
            raise ValueError(
                f"{meta_path}: {key}={saved!r} is outside the folder (the hierarchy was given its {key} as a path): "
                f"it is not read unless you trust this folder and pass HierarchicalForgER.load(..., "
                "allow_external_demonstrations=True)"
            )
        return saved, False
    return os.fspath(file_in_folder(root, saved, key, meta_path)), True


def save_source(source: Any, path: pathlib.Path) -> Optional[str]:
    """
    How :meth:`~sb3_forger.hierarchy.HierarchicalForgER.save` keeps a demonstration source: a path as it is, episodes
    in ``path``.
    """
    if source is None or isinstance(source, str):
        return source
    save_demonstrations_npz(source, path)
    return path.name


@dataclasses.dataclass
class SavedHierarchy:
    """
    What a saved hierarchy folder holds, as :func:`read_saved_hierarchy` found it: every file inside the folder, every
    class trusted; nothing of the models or demonstrations read yet.

    :param meta_path: The folder's ``hierarchy.json``.
    :param settings: Its ``settings`` entry (the hierarchy's constructor settings).
    :param policy: The policy: an alias such as ``"MultiInputPolicy"``, or the checked class.
    :param model_class: The default model class, checked.
    :param tensorboard_log: The tensorboard folder, or None.
    :param chain_path: The chain file.
    :param entries: One entry per model (subgoals, then survival options): ``file``, ``class``, ``given``,
        ``demo_has_extra``, ``replay_buffer``.
    :param model_classes: Each model's class, checked.
    :param model_files: Each model's zip, inside the folder.
    :param buffer_files: Each model's replay buffer file inside the folder, or None.
    :param demonstrations: Where the demonstrations are read from, and whether that is a file of the folder
        (:func:`saved_source_path`).
    :param shared_demonstrations: The same for the shared demonstrations.
    :param counters: The ``counters`` entry (steps, episodes, statistics windows).
    """

    meta_path: pathlib.Path
    settings: Dict[str, Any]
    policy: Union[str, type]
    model_class: type
    tensorboard_log: Optional[str]
    chain_path: pathlib.Path
    entries: List[Dict[str, Any]]
    model_classes: List[type]
    model_files: List[pathlib.Path]
    buffer_files: List[Optional[pathlib.Path]]
    demonstrations: Tuple[Optional[str], bool]
    shared_demonstrations: Tuple[Optional[str], bool]
    counters: Dict[str, Any]


def read_saved_hierarchy(
    path: PathType, trusted_classes: Iterable[type] = (), allow_external_demonstrations: bool = False
) -> SavedHierarchy:
    """
    Read a saved hierarchy's ``hierarchy.json`` and check every entry before anything is imported or read: the files
    it names (models, replay buffers, chain, demonstrations) must resolve, symbolic links followed, to files inside
    the folder; the classes it names must be trusted (:func:`saved_class`). A ``ValueError`` names the first entry
    that is not.

    :param path: The folder.
    :param trusted_classes: Classes of other packages the folder may name, matched by ``"module:QualName"``.
    :param allow_external_demonstrations: Read demonstrations kept as a path outside the folder.
    :return: What the folder holds.
    """
    folder = pathlib.Path(path)
    meta_path = folder / META_FILE
    if not meta_path.is_file():
        raise ValueError(f"{folder} is not a saved HierarchicalForgER (no {META_FILE})")
    with open(meta_path, encoding="utf-8") as file:
        meta = json.load(file)
    if not isinstance(meta, dict) or meta.get("format") != HIERARCHY_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else meta
        raise ValueError(f"{meta_path}: format {found!r} is not {HIERARCHY_FORMAT!r}")
    trusted: Dict[str, type] = {}
    for trusted_class in trusted_classes:
        if not isinstance(trusted_class, type):
            raise ValueError(f"trusted_classes holds {trusted_class!r}, which is not a class")
        trusted[class_path(trusted_class)] = trusted_class

    root = folder.resolve()
    settings = meta["settings"]
    policy = settings["policy"]
    if not isinstance(policy, str):
        raise ValueError(f"{meta_path}: settings.policy={policy!r} must be a policy alias or 'module:QualName'")
    tensorboard_log = settings["tensorboard_log"]
    if tensorboard_log is not None and not isinstance(tensorboard_log, str):
        raise ValueError(f"{meta_path}: settings.tensorboard_log={tensorboard_log!r} must be a folder name or null")
    entries = meta["subgoals"]
    if not isinstance(entries, list) or not all(isinstance(entry, dict) for entry in entries):
        raise ValueError(f"{meta_path}: subgoals must be a list of one entry per model (subgoals, then survival options)")
    return SavedHierarchy(
        meta_path=meta_path,
        settings=settings,
        policy=saved_class(policy, BasePolicy, "settings.policy", meta_path, trusted) if ":" in policy else policy,
        model_class=saved_class(settings["model_class"], OffPolicyAlgorithm, "settings.model_class", meta_path, trusted),
        tensorboard_log=tensorboard_log,
        chain_path=file_in_folder(root, CHAIN_FILE, "the chain file", meta_path),
        entries=entries,
        model_classes=[
            saved_class(entry["class"], OffPolicyAlgorithm, f"subgoals[{i}].class", meta_path, trusted)
            for i, entry in enumerate(entries)
        ],
        model_files=[file_in_folder(root, entry["file"], f"subgoals[{i}].file", meta_path) for i, entry in enumerate(entries)],
        buffer_files=[
            (
                file_in_folder(root, entry["replay_buffer"], f"subgoals[{i}].replay_buffer", meta_path)
                if entry.get("replay_buffer")
                else None
            )
            for i, entry in enumerate(entries)
        ],
        demonstrations=saved_source_path(
            root, meta["demonstrations"], "demonstrations", meta_path, allow_external_demonstrations
        ),
        # absent from hierarchies saved before shared demonstrations existed
        shared_demonstrations=saved_source_path(
            root, meta.get("shared_demonstrations"), "shared_demonstrations", meta_path, allow_external_demonstrations
        ),
        counters=meta["counters"],
    )
