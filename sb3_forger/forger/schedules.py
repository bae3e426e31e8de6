"""
Demo ratio schedules ("forgetting functions") for ForgER.

ForgER (Forgetful Experience Replay, Skrynnik et al. 2020) trains on batches that mix transitions from the demonstration
buffer with transitions collected by the agent. The share of each batch drawn from the demonstrations, the *demo ratio*,
is lowered by a *forgetting function* ``f(k)`` as training goes on, so that the agent relies on the (possibly imperfect)
demonstrations early and on its own experience later.

In the paper the forgetting function is linear: the demo ratio starts at 1 and falls linearly to 0 by episode ``d``, after
which only agent data is used (:class:`LinearForgetting`). The ablations compare it against a constant share of 0.5
(:class:`ConstantRatio`), forgetting the demonstrations at once (:class:`ConstantRatio` with ratio 0, see
:func:`parse_demo_ratio`), and DQfD, which keeps sampling demonstrations for the whole of training.
:class:`ExponentialForgetting` and :class:`StepForgetting` are provided as further options.

Every schedule maps the progress made since forging began, counted in episodes (the default, as in the paper) or in
timesteps, to a share in [0, 1]. Schedules are called once per gradient step, so they use plain float arithmetic only.
They can be given as objects or, for hyperparameter files such as those of the RL Zoo, as strings read by
:func:`parse_demo_ratio`, for example ``"linear(50, start=1.0, end=0.0)"`` or
``"exponential(20, floor=0.05, unit='timesteps')"``.
"""

import abc
import ast
import dataclasses
import functools
import inspect
import math
import numbers
import re
from typing import Any, Callable, ClassVar, Dict, List, Tuple, Union

__all__ = [
    "UNITS",
    "ConstantRatio",
    "DemoRatioSchedule",
    "ExponentialForgetting",
    "LinearForgetting",
    "StepForgetting",
    "parse_demo_ratio",
]

#: Units in which the progress of a schedule can be counted.
UNITS = ("episodes", "timesteps")

ACCEPTED_FORMS = (
    "Accepted forms: a number in [0, 1] (a constant share), a DemoRatioSchedule instance, or one of the strings "
    "'0.5', 'constant(ratio)', 'linear(episodes, start=1.0, end=0.0)', 'exponential(half_life, floor=0.0, start=1.0)', "
    "'step(at, before=1.0, after=0.0)', 'forget_at_once' (alias 'at_once', a constant share of 0); "
    "each call may add unit='episodes' (default) or unit='timesteps'."
)
_PREFIX = "Invalid demo_ratio"

# What a numeric parameter must be: a test of its float value and the words the error message uses for it
_Check = Tuple[Callable[[float], bool], str]
_SHARE: _Check = (lambda x: 0.0 <= x <= 1.0, "a share of the batch between 0 and 1 (inclusive)")
_POSITIVE: _Check = (lambda x: x > 0.0, "a positive number of episodes or timesteps")  # the schedules divide by it
_NON_NEGATIVE: _Check = (lambda x: x >= 0.0, "zero or a positive number of episodes or timesteps")


def _invalid(detail: str) -> ValueError:
    """
    :param detail: What is wrong and how to fix it.
    :return: The error to raise, naming ``demo_ratio`` and the accepted forms.
    """
    return ValueError(f"{_PREFIX}: {detail}. {ACCEPTED_FORMS}")


def _number(name: str, value: Any, check: _Check) -> float:
    """
    :param name: Name of the parameter, used in the error message.
    :param value: A real number; booleans are refused, as ``True`` for a share is almost certainly a mistake.
    :param check: What the number must be.
    :return: The value as a finite float, with ``-0.0`` turned into ``0.0`` so that the repr reads well.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _invalid(f"`{name}` must be a real number, got {value!r} of type {type(value).__name__}")
    try:
        result = float(value) + 0.0
    except OverflowError:  # an integer too large for a float
        result = math.inf
    if not math.isfinite(result):
        raise _invalid(f"`{name}` must be a finite number, got {value!r}")
    if not check[0](result):
        raise _invalid(f"`{name}` must be {check[1]}, got {value!r}")
    return result


class DemoRatioSchedule(abc.ABC):
    """
    Base class of the demo ratio schedules: the share of each training batch drawn from the demonstrations.

    A schedule maps the progress made since forging began to a share in [0, 1]; negative progress counts as zero.
    Subclasses are frozen dataclasses, hence picklable, hashable and compared by parameters, and their repr is a
    string that :func:`parse_demo_ratio` reads back to an equal schedule.
    """

    #: Function name used by :meth:`__repr__` and :func:`parse_demo_ratio`.
    spec_name: ClassVar[str] = ""
    #: What each numeric parameter must be, in the order of the constructor.
    _checks: ClassVar[Dict[str, _Check]] = {}
    #: What the progress counts: ``"episodes"`` (default, as in the paper) or ``"timesteps"``.
    unit: str

    def __post_init__(self) -> None:
        # Storing floats makes LinearForgetting(50) equal to LinearForgetting(50.0), with the same hash and repr;
        # frozen dataclasses refuse plain assignment, hence object.__setattr__
        for name, check in self._checks.items():
            object.__setattr__(self, name, _number(name, getattr(self, name), check))
        unit = self.unit.strip().lower() if isinstance(self.unit, str) else None
        if unit not in UNITS:
            raise _invalid(f"`unit` must be 'episodes' or 'timesteps', got {self.unit!r}")
        object.__setattr__(self, "unit", unit)

    @abc.abstractmethod
    def __call__(self, progress: float) -> float:
        """
        :param progress: Episodes or timesteps (according to ``unit``) counted since forging began.
        :return: The share of demonstrations in a batch, in [0, 1].
        """

    def value(self, episodes: int, timesteps: int) -> float:
        """
        Share of demonstrations in a batch, picking the counter that matches ``unit``.

        :param episodes: Episodes completed since forging began.
        :param timesteps: Timesteps taken since forging began.
        :return: The share, in [0, 1].
        """
        return self(timesteps if self.unit == "timesteps" else episodes)

    def __repr__(self) -> str:
        first, *rest = self._checks
        head: float = getattr(self, first)
        # A duration or point in training reads best as an integer, "linear(50)"; a share stays a float, "constant(1.0)"
        as_int = self._checks[first] is not _SHARE and head.is_integer() and abs(head) < 2.0**53
        args = [str(int(head)) if as_int else repr(head), *(f"{name}={getattr(self, name)!r}" for name in [*rest, "unit"])]
        return f"{self.spec_name}({', '.join(args)})"


@dataclasses.dataclass(frozen=True, repr=False)
class ConstantRatio(DemoRatioSchedule):
    """
    Constant share of demonstrations, e.g. the 0.5 of the paper's ablation; ``ConstantRatio(0.0)`` forgets the
    demonstrations at once: from the start of forging, batches contain agent data only.

    :param ratio: Share of each batch drawn from the demonstrations, in [0, 1].
    :param unit: ``"episodes"`` (default) or ``"timesteps"``; it does not change the value, but all schedules have one.
    """

    ratio: float
    unit: str = "episodes"
    spec_name = "constant"
    _checks = {"ratio": _SHARE}

    def __call__(self, progress: float) -> float:
        return self.ratio


@dataclasses.dataclass(frozen=True, repr=False)
class LinearForgetting(DemoRatioSchedule):
    """
    The paper's forgetting function: linear from ``start`` to ``end``, then constant.

    ``f(k) = start + (end - start) * k / episodes`` for ``0 <= k <= episodes`` and ``f(k) = end`` afterwards. With the
    defaults the share falls from 1 to 0 by episode ``episodes`` (``d`` in the paper). ``end`` may exceed ``start``,
    which gives an increasing share.

    :param episodes: Progress at which the share reaches ``end``: a number of episodes by default, of timesteps when
        ``unit="timesteps"``. Must be positive.
    :param start: Share at the start of forging, in [0, 1].
    :param end: Share from ``episodes`` on, in [0, 1].
    :param unit: What the progress counts: ``"episodes"`` (default) or ``"timesteps"``.
    """

    episodes: float
    start: float = 1.0
    end: float = 0.0
    unit: str = "episodes"
    spec_name = "linear"
    _checks = {"episodes": _POSITIVE, "start": _SHARE, "end": _SHARE}

    def __call__(self, progress: float) -> float:
        if progress <= 0:
            return self.start
        if progress >= self.episodes:
            return self.end
        share = self.start + (self.end - self.start) * (progress / self.episodes)
        # Rounding could take the share just outside the segment between start and end
        return min(max(share, min(self.start, self.end)), max(self.start, self.end))


@dataclasses.dataclass(frozen=True, repr=False)
class ExponentialForgetting(DemoRatioSchedule):
    """
    Exponential decay of the share towards a floor: ``f(k) = floor + (start - floor) * 0.5 ** (k / half_life)``, the
    distance to ``floor`` halves every ``half_life`` episodes (or timesteps).

    :param half_life: Progress over which the distance between the share and ``floor`` halves. Must be positive.
    :param floor: Share approached as training goes on, in [0, 1].
    :param start: Share at the start of forging, in [0, 1].
    :param unit: What the progress counts: ``"episodes"`` (default) or ``"timesteps"``.
    """

    half_life: float
    floor: float = 0.0
    start: float = 1.0
    unit: str = "episodes"
    spec_name = "exponential"
    _checks = {"half_life": _POSITIVE, "floor": _SHARE, "start": _SHARE}

    def __call__(self, progress: float) -> float:
        if progress <= 0:
            return self.start
        share = self.floor + (self.start - self.floor) * 0.5 ** (progress / self.half_life)
        return min(max(share, min(self.start, self.floor)), max(self.start, self.floor))


@dataclasses.dataclass(frozen=True, repr=False)
class StepForgetting(DemoRatioSchedule):
    """
    Share that switches once: ``before`` while the progress is below ``at``, ``after`` from ``at`` on.

    :param at: Progress at which the share switches to ``after``. Must be zero or positive; with ``at=0`` the share is
        ``after`` from the very start of forging.
    :param before: Share before ``at``, in [0, 1].
    :param after: Share from ``at`` on, in [0, 1].
    :param unit: What the progress counts: ``"episodes"`` (default) or ``"timesteps"``.
    """

    at: float
    before: float = 1.0
    after: float = 0.0
    unit: str = "episodes"
    spec_name = "step"
    _checks = {"at": _NON_NEGATIVE, "before": _SHARE, "after": _SHARE}

    def __call__(self, progress: float) -> float:
        return self.before if progress < self.at else self.after


# Forgetting at once gives the values of StepForgetting(at=0), and is represented as ConstantRatio(0.0)
_forget_at_once = functools.partial(ConstantRatio, 0.0)
_FUNCTIONS: Dict[str, Callable[..., DemoRatioSchedule]] = {
    "constant": ConstantRatio,
    "linear": LinearForgetting,
    "exponential": ExponentialForgetting,
    "step": StepForgetting,
    "forget_at_once": _forget_at_once,
    "at_once": _forget_at_once,
}
# A function name, optionally followed by its arguments in parentheses (none of which can hold a comma)
_CALL = re.compile(r"\s*([A-Za-z_]\w*)\s*(?:\((.*)\))?\s*", re.DOTALL)
_KEYWORD = re.compile(r"\s*([A-Za-z_]\w*)\s*=(?!=)(.*)", re.DOTALL)


def _literal(text: str) -> Union[int, float, str, None]:
    """
    :param text: A literal number (optionally signed) or a quoted string, read with :func:`ast.literal_eval`, which
        never runs code.
    :return: Its value, or ``None`` if ``text`` is anything else (booleans and ``None`` included).
    """
    try:
        value = ast.literal_eval(text.strip())
    except (SyntaxError, ValueError, TypeError, RecursionError, MemoryError):
        return None
    return value if isinstance(value, (int, float, str)) and not isinstance(value, bool) else None


def _parse_string(spec: str) -> DemoRatioSchedule:
    """
    :param spec: A number, a function name, or a call of one with literal arguments.
    :return: The schedule.
    """
    if not spec.strip():
        raise _invalid("the string is empty")
    match = _CALL.fullmatch(spec)
    if match is None:
        value = _literal(spec)
        if value is None or isinstance(value, str):
            raise _invalid("the string could not be parsed as a number or a call such as 'linear(50)'")
        return ConstantRatio(value)

    name = match.group(1).lower()
    if name not in _FUNCTIONS:
        raise _invalid(f"unknown schedule function {match.group(1)!r}, expected one of {', '.join(map(repr, _FUNCTIONS))}")
    pieces = (match.group(2) or "").split(",")
    if not pieces[-1].strip():  # no arguments, or a trailing comma as in "linear(50,)"
        pieces.pop()
    args: List[Union[int, float, str]] = []
    kwargs: Dict[str, Union[int, float, str]] = {}
    for piece in pieces:
        keyword = _KEYWORD.fullmatch(piece)
        value = _literal(keyword.group(2) if keyword else piece)
        if value is None:
            raise _invalid(
                f"arguments must be literal numbers or quoted strings, got {piece.strip()!r} "
                "(write unit='timesteps' with quotes, and no expressions, booleans or None)"
            )
        if keyword:
            kwargs[keyword.group(1)] = value
        elif kwargs:
            raise _invalid(f"positional argument {piece.strip()!r} follows a keyword argument")
        else:
            args.append(value)
    signature = inspect.signature(_FUNCTIONS[name])
    try:
        signature.bind(*args, **kwargs)
    except TypeError as exc:
        params = [p.name if p.default is p.empty else f"{p.name}={p.default!r}" for p in signature.parameters.values()]
        raise _invalid(f"wrong arguments for {name}(): {exc}; it is called as {name}({', '.join(params)})") from None
    return _FUNCTIONS[name](*args, **kwargs)


def parse_demo_ratio(spec: Union[float, int, str, DemoRatioSchedule]) -> DemoRatioSchedule:
    """
    Build a demo ratio schedule from a schedule, a number or a string.

    Strings make it possible to give the schedule in hyperparameter files; they are never evaluated. Function names
    are case-insensitive, whitespace is ignored, and every call may add ``unit='episodes'`` or ``unit='timesteps'``:

    - a number such as ``"0.5"``, or ``"constant(ratio)"``: :class:`ConstantRatio`
    - ``"linear(episodes, start=1.0, end=0.0)"``: :class:`LinearForgetting`
    - ``"exponential(half_life, floor=0.0, start=1.0)"``: :class:`ExponentialForgetting`
    - ``"step(at, before=1.0, after=0.0)"``: :class:`StepForgetting`
    - ``"forget_at_once"`` or ``"at_once"`` (with or without parentheses): ``ConstantRatio(0.0)``, i.e. no
      demonstrations from the start of forging (the same values as ``StepForgetting(at=0)``)

    Arguments may be positional or keyword and must be literal numbers, except ``unit``, a quoted string.
    The ``repr`` of every schedule is an accepted string that gives back an equal schedule.

    :param spec: A schedule (returned as is), a number in [0, 1] (a constant share) or a string as above.
    :return: The schedule.
    :raises ValueError: If ``spec`` or one of its parameters is invalid; the message names ``demo_ratio``, the bad
        value and the accepted forms.
    """
    if isinstance(spec, DemoRatioSchedule):
        return spec
    try:
        if isinstance(spec, str):
            return _parse_string(spec)
        if isinstance(spec, bool):
            raise _invalid("booleans are not accepted, give a share between 0 and 1 such as 0.5 or a schedule")
        if isinstance(spec, numbers.Real):
            return ConstantRatio(spec)
        raise _invalid(f"expected a number, a string or a DemoRatioSchedule, got {type(spec).__name__}")
    except ValueError as exc:
        # The schedules cannot know the value they were parsed from: restate their message with it
        raise ValueError(str(exc).replace(_PREFIX, f"{_PREFIX} {spec!r}", 1)) from None
