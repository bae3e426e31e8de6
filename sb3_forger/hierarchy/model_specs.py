"""How each model of a :class:`~sb3_forger.hierarchy.HierarchicalForgER` is built: its class and constructor arguments."""

import os
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Type, Union

import numpy as np
import torch as th
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_forger.forger.learner import ForgERMixin
from sb3_forger.hierarchy.chain import SubgoalChain

__all__ = ["ModelSpec", "check_off_policy_class", "model_label", "model_specs"]

# constructor arguments the hierarchy sets itself for every model
RESERVED_KWARGS = ("env", "demonstrations", "_init_setup_model", "tensorboard_log")
# subgoal_kwargs entries that are not constructor arguments
_SUBGOAL_ONLY_KWARGS = ("model", "model_class")


class ModelSpec(NamedTuple):
    """One model of a hierarchy: its class, its constructor's keyword arguments, or the model given to use as it is."""

    model_class: Type[OffPolicyAlgorithm]
    kwargs: Dict[str, Any]
    given: Any


def check_off_policy_class(model_class: Any, where: str) -> None:
    """Refuse anything but a Stable-Baselines3 off-policy algorithm class; ``where`` names the argument."""
    if not (isinstance(model_class, type) and issubclass(model_class, OffPolicyAlgorithm)):
        raise ValueError(
            f"{where}={model_class!r} is not a Stable-Baselines3 off-policy algorithm class: use ForgERDQN (the default), "
            "DQN or another OffPolicyAlgorithm subclass"
        )


def model_label(chain: SubgoalChain, index: int) -> str:
    """How logs and messages name model ``index`` of a hierarchy on ``chain``."""
    n = len(chain)
    return str(chain[index]) if index < n else f"survival option {chain.survival[index - n]}"


def model_specs(
    chain: SubgoalChain,
    model_class: Type[OffPolicyAlgorithm],
    model_kwargs: Optional[Dict[str, Any]],
    subgoal_kwargs: Optional[Mapping[Union[int, str], Dict[str, Any]]],
    segments: Sequence[Sequence[Any]],
    device: Union[th.device, str],
    verbose: int,
    seed: Optional[int],
) -> List[ModelSpec]:
    """
    How each model of a hierarchy is built (subgoals, then survival options), every entry checked before any model
    is: ``model_kwargs`` for all, then ``subgoal_kwargs`` by item or option name, then by model index (an index wins).

    :param chain: The chain.
    :param model_class: The default model class.
    :param model_kwargs: Keyword arguments of every model's constructor.
    :param subgoal_kwargs: Per-model overrides (see :class:`~sb3_forger.hierarchy.HierarchicalForgER`): constructor
        arguments, ``"model_class"``, or ``"model"`` (a model or the path of a saved one, used as it is).
    :param segments: Each model's demonstration segments: a ForgER model with ``pretrain_steps`` needs some.
    :param device: Device of the models, unless their kwargs say otherwise.
    :param verbose: Verbosity of the models, unless their kwargs say otherwise.
    :param seed: The hierarchy's seed: model ``i`` gets ``seed + i`` unless its kwargs say otherwise.
    :return: One spec per model.
    """
    n_models = len(chain) + len(chain.survival)
    base = dict(model_kwargs or {})
    for name in (*RESERVED_KWARGS, *_SUBGOAL_ONLY_KWARGS):
        if name in base:
            raise ValueError(
                f"model_kwargs may not set {name!r}: the hierarchy sets env, demonstrations and logging for every "
                "subgoal model; give a model or model class for one subgoal with subgoal_kwargs={i: {...}}"
            )
    by_index: Dict[int, Dict[str, Any]] = {}
    by_name: Dict[str, Dict[str, Any]] = {}
    names = [*chain.items, *(option.label for option in chain.survival)]
    for key, kwargs in dict(subgoal_kwargs or {}).items():
        if not isinstance(kwargs, Mapping):
            raise ValueError(f"subgoal_kwargs[{key!r}] must be a dict of keyword arguments, got {type(kwargs).__name__}")
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            if not 0 <= int(key) < n_models:
                raise ValueError(
                    f"subgoal_kwargs key {key} is not a model index: the chain has {len(chain)} subgoals and "
                    f"{len(chain.survival)} survival options"
                )
            by_index[int(key)] = dict(kwargs)
        elif isinstance(key, str):
            if key not in names:
                raise ValueError(
                    f"subgoal_kwargs key {key!r} is neither an item of the chain {chain.items} nor a survival "
                    f"option's name {names[len(chain):]}"
                )
            by_name[key] = dict(kwargs)
        else:
            raise ValueError(f"subgoal_kwargs keys must be model indices, item names or option names, got {key!r}")
    specs = []
    for i, name in enumerate(names):
        subgoal = model_label(chain, i)
        kwargs = {"verbose": verbose, "device": device, **base}
        kwargs.update({**by_name.get(name, {}), **by_index.get(i, {})})
        for reserved in RESERVED_KWARGS:
            if reserved in kwargs:
                raise ValueError(f"subgoal_kwargs for subgoal {i} ({subgoal}) may not set {reserved!r}")
        cls = kwargs.pop("model_class", model_class)
        check_off_policy_class(cls, f"subgoal_kwargs[{i}]['model_class']")
        given = kwargs.pop("model", None)
        if given is not None:
            if isinstance(given, (str, os.PathLike)):
                path = os.fspath(given)
                if not (os.path.isfile(path) or os.path.isfile(path + ".zip")):
                    raise ValueError(f"subgoal_kwargs[{i}]['model']={path!r}: no saved model there")
            elif not isinstance(given, OffPolicyAlgorithm):
                raise ValueError(
                    f"subgoal_kwargs[{i}]['model'] must be an SB3 off-policy model or the path of one, got "
                    f"{type(given).__name__}"
                )
        else:
            if seed is not None:
                kwargs.setdefault("seed", seed + i)
            pretrain_steps = kwargs.get("pretrain_steps", 0)
            if issubclass(cls, ForgERMixin) and pretrain_steps and not segments[i]:
                reason = (
                    "the demonstrations never meet its condition"
                    if i >= len(chain)
                    else f"none of the {sum(len(parts) for parts in segments[: len(chain)])} segments reaches it in chain "
                    "order"
                )
                raise ValueError(
                    f"model {i} ({subgoal}) has pretrain_steps={pretrain_steps} but no demonstration segment "
                    f"({reason}, or no demonstrations were given): set subgoal_kwargs={{{i}: {{'pretrain_steps': 0}}}}, "
                    "change the chain, or give more demonstrations"
                )
        specs.append(ModelSpec(cls, kwargs, given))
    return specs
