"""
What loading a saved :class:`~sb3_forger.hierarchy.HierarchicalForgER` folder may read and import, checked before
anything is: files named by ``hierarchy.json`` must lie inside the folder, classes must belong to a trusted package
(or be vouched for by the caller), demonstrations kept as an outside path are read only on request.
"""

import importlib
import os
import pathlib
import re
from typing import Any, Mapping, Optional, Tuple

from sb3_forger.demonstrations import save_demonstrations_npz
from sb3_forger.demonstrations.minari import is_minari_source

__all__ = ["TRUSTED_PACKAGES", "class_path", "file_in_folder", "save_source", "saved_class", "saved_source_path"]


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
