"""
Demo ratio schedules ("forgetting functions") for ForgER.

ForgER (Forgetful Experience Replay, Skrynnik et al. 2020) trains on batches that mix transitions
from the demonstration buffer with transitions collected by the agent. The share of each batch that
is drawn from the demonstrations, the *demo ratio*, is not fixed: a *forgetting function* ``f(k)``
lowers it as training goes on, so that the agent relies on the (possibly imperfect) demonstrations
early and on its own experience later.

In the paper the forgetting function is linear: the demo ratio starts at 1 and falls linearly to 0
by episode ``d``, after which only agent data is used (:class:`LinearForgetting`). The ablations
compare it against a constant share of 0.5 (:class:`ConstantRatio`), forgetting the demonstrations
at once (:class:`ConstantRatio` with ratio 0, see :func:`parse_demo_ratio`), and DQfD, which keeps
sampling demonstrations for the whole of training. :class:`ExponentialForgetting` and
:class:`StepForgetting` are provided as further options.

Every schedule maps the progress made since forging began, counted in episodes (the default, as in
the paper) or in timesteps, to a share in [0, 1]. Schedules are called once per gradient step, so
they use plain float arithmetic only. They can be given as objects or, for hyperparameter files such
as those of the RL Zoo, as strings read by :func:`parse_demo_ratio`, for example
``"linear(50, start=1.0, end=0.0)"`` or ``"exponential(20, floor=0.05, unit='timesteps')"``.
"""

import abc
import ast
import inspect
import math
import numbers
from typing import Any, Callable, Dict, List, Tuple, Union

__all__ = [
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


class _InvalidDemoRatio(ValueError):
    """
    Raised when a demo ratio parameter is invalid.

    The full message names ``demo_ratio``, the problem and the accepted forms; ``detail`` keeps the
    problem alone so that :func:`parse_demo_ratio` can restate it together with the string it parsed.

    :param detail: What is wrong and how to fix it.
    :param spec: The value given to :func:`parse_demo_ratio`, if the error arose there.
    :param has_spec: Whether ``spec`` was given (it may itself be ``None``).
    """

    def __init__(self, detail: str, spec: Any = None, has_spec: bool = False) -> None:
        self.detail = detail
        where = f"Invalid demo_ratio {spec!r}" if has_spec else "Invalid demo_ratio"
        super().__init__(f"{where}: {detail}. {ACCEPTED_FORMS}")

    def __reduce__(self) -> Tuple[Any, ...]:
        return (ValueError, self.args)


def _as_float(name: str, value: Any) -> float:
    """
    Convert a parameter to a finite float, refusing booleans and non-numbers.

    :param name: Name of the parameter, used in the error message.
    :param value: The value to convert.
    :return: The value as a float (``-0.0`` is turned into ``0.0``).
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _InvalidDemoRatio(f"`{name}` must be a real number, got {value!r} of type {type(value).__name__}")
    try:
        result = float(value)
    except (OverflowError, ValueError) as exc:
        raise _InvalidDemoRatio(f"`{name}` must be a finite number, got {value!r}") from exc
    if not math.isfinite(result):
        raise _InvalidDemoRatio(f"`{name}` must be a finite number, got {value!r}")
    return result + 0.0


def _share(name: str, value: Any) -> float:
    """
    Validate a share of the batch.

    :param name: Name of the parameter, used in the error message.
    :param value: The share.
    :return: The share as a float in [0, 1].
    """
    result = _as_float(name, value)
    if not 0.0 <= result <= 1.0:
        raise _InvalidDemoRatio(f"`{name}` must be a share of the batch between 0 and 1 (inclusive), got {value!r}")
    return result


def _positive(name: str, value: Any) -> float:
    """
    Validate a strictly positive duration.

    :param name: Name of the parameter, used in the error message.
    :param value: The duration.
    :return: The duration as a float greater than 0.
    """
    result = _as_float(name, value)
    if result <= 0.0:
        raise _InvalidDemoRatio(f"`{name}` must be a positive number of episodes or timesteps, got {value!r}")
    return result


def _non_negative(name: str, value: Any) -> float:
    """
    Validate a non-negative point in training.

    :param name: Name of the parameter, used in the error message.
    :param value: The point in training.
    :return: The point as a float greater than or equal to 0.
    """
    result = _as_float(name, value)
    if result < 0.0:
        raise _InvalidDemoRatio(f"`{name}` must be zero or a positive number of episodes or timesteps, got {value!r}")
    return result


def _unit(value: Any) -> str:
    """
    Validate the unit in which progress is counted.

    :param value: ``"episodes"`` or ``"timesteps"`` (case and surrounding whitespace are ignored).
    :return: The normalised unit.
    """
    if isinstance(value, str) and value.strip().lower() in UNITS:
        return value.strip().lower()
    raise _InvalidDemoRatio(f"`unit` must be 'episodes' or 'timesteps', got {value!r}")


def _format_count(value: float) -> str:
    """
    Format a number of episodes or timesteps so that it reads back as the same float.

    :param value: The number.
    :return: An integer literal when the number is integral, else the float's repr.
    """
    if value.is_integer() and abs(value) < 2.0**53:
        return str(int(value))
    return repr(value)


class DemoRatioSchedule(abc.ABC):
    """
    Base class of the demo ratio schedules: the share of each training batch drawn from the demonstrations.

    A schedule maps the progress made since forging began to a share in [0, 1]. Negative progress is
    treated as zero.

    :param unit: What the progress counts: ``"episodes"`` (default, as in the paper) or ``"timesteps"``.
    """

    #: Function name used by :meth:`__repr__` and :func:`parse_demo_ratio`.
    spec_name: str = ""

    def __init__(self, unit: str = "episodes") -> None:
        self._unit = _unit(unit)
        self._uses_timesteps = self._unit == "timesteps"

    @property
    def unit(self) -> str:
        """What the progress counts: ``"episodes"`` or ``"timesteps"``."""
        return self._unit

    @abc.abstractmethod
    def __call__(self, progress: float) -> float:
        """
        Share of demonstrations in a batch.

        :param progress: Episodes or timesteps (according to ``unit``) counted since forging began.
        :return: The share, in [0, 1].
        """

    def value(self, episodes: int, timesteps: int) -> float:
        """
        Share of demonstrations in a batch, picking the counter that matches ``unit``.

        :param episodes: Episodes completed since forging began.
        :param timesteps: Timesteps taken since forging began.
        :return: The share, in [0, 1].
        """
        return self(timesteps if self._uses_timesteps else episodes)

    @abc.abstractmethod
    def _key(self) -> Tuple[float, ...]:
        """
        Numeric parameters of the schedule, used for equality and hashing.

        :return: The parameters, in the order of the constructor.
        """

    @abc.abstractmethod
    def _repr_args(self) -> List[str]:
        """
        Arguments of the schedule as they appear in :meth:`__repr__`, without ``unit``.

        :return: The formatted arguments, positional ones first.
        """

    def __repr__(self) -> str:
        args = [*self._repr_args(), f"unit={self._unit!r}"]
        return f"{self.spec_name}({', '.join(args)})"

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        assert isinstance(other, DemoRatioSchedule)
        return self._unit == other._unit and self._key() == other._key()

    def __hash__(self) -> int:
        return hash((type(self).__name__, self._unit, self._key()))


class ConstantRatio(DemoRatioSchedule):
    """
    Constant share of demonstrations, e.g. the 0.5 of the paper's ablation.

    ``ConstantRatio(0.0)`` forgets the demonstrations at once: from the start of forging, batches
    contain agent data only.

    :param ratio: Share of each batch drawn from the demonstrations, in [0, 1].
    :param unit: What the progress counts: ``"episodes"`` (default) or ``"timesteps"``.
        It does not change the value, but is kept so that all schedules share one interface.
    """

    spec_name = "constant"

    def __init__(self, ratio: float, unit: str = "episodes") -> None:
        self._ratio = _share("ratio", ratio)
        super().__init__(unit=unit)

    @property
    def ratio(self) -> float:
        """Share of each batch drawn from the demonstrations."""
        return self._ratio

    def __call__(self, progress: float) -> float:
        """
        Share of demonstrations in a batch.

        :param progress: Episodes or timesteps since forging began (ignored).
        :return: ``ratio``.
        """
        return self._ratio

    def _key(self) -> Tuple[float, ...]:
        return (self._ratio,)

    def _repr_args(self) -> List[str]:
        return [repr(self._ratio)]


class LinearForgetting(DemoRatioSchedule):
    """
    The paper's forgetting function: linear from ``start`` to ``end``, then constant.

    ``f(k) = start + (end - start) * k / episodes`` for ``0 <= k <= episodes`` and ``f(k) = end``
    afterwards. With the defaults the share falls from 1 to 0 by episode ``episodes`` (``d`` in the
    paper). ``end`` may exceed ``start``, which gives an increasing share.

    :param episodes: Progress at which the share reaches ``end``. It is a number of episodes by
        default, and a number of timesteps when ``unit="timesteps"``. Must be positive.
    :param start: Share at the start of forging, in [0, 1].
    :param end: Share from ``episodes`` on, in [0, 1].
    :param unit: What the progress counts: ``"episodes"`` (default) or ``"timesteps"``.
    """

    spec_name = "linear"

    def __init__(self, episodes: float, start: float = 1.0, end: float = 0.0, unit: str = "episodes") -> None:
        self._episodes = _positive("episodes", episodes)
        self._start = _share("start", start)
        self._end = _share("end", end)
        super().__init__(unit=unit)
        self._low = min(self._start, self._end)
        self._high = max(self._start, self._end)

    @property
    def episodes(self) -> float:
        """Progress at which the share reaches ``end`` (in units of ``unit``)."""
        return self._episodes

    @property
    def start(self) -> float:
        """Share at the start of forging."""
        return self._start

    @property
    def end(self) -> float:
        """Share from ``episodes`` on."""
        return self._end

    def __call__(self, progress: float) -> float:
        """
        Share of demonstrations in a batch.

        :param progress: Episodes or timesteps (according to ``unit``) since forging began.
        :return: The share, in [0, 1].
        """
        if progress <= 0:
            return self._start
        if progress >= self._episodes:
            return self._end
        share = self._start + (self._end - self._start) * (progress / self._episodes)
        # Guard against rounding taking the share just outside the segment between start and end
        return min(max(share, self._low), self._high)

    def _key(self) -> Tuple[float, ...]:
        return (self._episodes, self._start, self._end)

    def _repr_args(self) -> List[str]:
        return [_format_count(self._episodes), f"start={self._start!r}", f"end={self._end!r}"]


class ExponentialForgetting(DemoRatioSchedule):
    """
    Exponential decay of the share towards a floor.

    ``f(k) = floor + (start - floor) * 0.5 ** (k / half_life)``: the distance to ``floor`` halves every
    ``half_life`` episodes (or timesteps).

    :param half_life: Progress over which the distance between the share and ``floor`` halves. Must be positive.
    :param floor: Share approached as training goes on, in [0, 1].
    :param start: Share at the start of forging, in [0, 1].
    :param unit: What the progress counts: ``"episodes"`` (default) or ``"timesteps"``.
    """

    spec_name = "exponential"

    def __init__(self, half_life: float, floor: float = 0.0, start: float = 1.0, unit: str = "episodes") -> None:
        self._half_life = _positive("half_life", half_life)
        self._floor = _share("floor", floor)
        self._start = _share("start", start)
        super().__init__(unit=unit)
        self._low = min(self._start, self._floor)
        self._high = max(self._start, self._floor)

    @property
    def half_life(self) -> float:
        """Progress over which the distance to ``floor`` halves (in units of ``unit``)."""
        return self._half_life

    @property
    def floor(self) -> float:
        """Share approached as training goes on."""
        return self._floor

    @property
    def start(self) -> float:
        """Share at the start of forging."""
        return self._start

    def __call__(self, progress: float) -> float:
        """
        Share of demonstrations in a batch.

        :param progress: Episodes or timesteps (according to ``unit``) since forging began.
        :return: The share, in [0, 1].
        """
        if progress <= 0:
            return self._start
        share = self._floor + (self._start - self._floor) * 0.5 ** (progress / self._half_life)
        return min(max(share, self._low), self._high)

    def _key(self) -> Tuple[float, ...]:
        return (self._half_life, self._floor, self._start)

    def _repr_args(self) -> List[str]:
        return [_format_count(self._half_life), f"floor={self._floor!r}", f"start={self._start!r}"]


class StepForgetting(DemoRatioSchedule):
    """
    Share that switches once: ``before`` while the progress is below ``at``, ``after`` from ``at`` on.

    :param at: Progress at which the share switches to ``after``. Must be zero or positive; with
        ``at=0`` the share is ``after`` from the very start of forging.
    :param before: Share before ``at``, in [0, 1].
    :param after: Share from ``at`` on, in [0, 1].
    :param unit: What the progress counts: ``"episodes"`` (default) or ``"timesteps"``.
    """

    spec_name = "step"

    def __init__(self, at: float, before: float = 1.0, after: float = 0.0, unit: str = "episodes") -> None:
        self._at = _non_negative("at", at)
        self._before = _share("before", before)
        self._after = _share("after", after)
        super().__init__(unit=unit)

    @property
    def at(self) -> float:
        """Progress at which the share switches to ``after`` (in units of ``unit``)."""
        return self._at

    @property
    def before(self) -> float:
        """Share before ``at``."""
        return self._before

    @property
    def after(self) -> float:
        """Share from ``at`` on."""
        return self._after

    def __call__(self, progress: float) -> float:
        """
        Share of demonstrations in a batch.

        :param progress: Episodes or timesteps (according to ``unit``) since forging began.
        :return: ``before`` if ``progress < at``, else ``after``.
        """
        return self._before if progress < self._at else self._after

    def _key(self) -> Tuple[float, ...]:
        return (self._at, self._before, self._after)

    def _repr_args(self) -> List[str]:
        return [_format_count(self._at), f"before={self._before!r}", f"after={self._after!r}"]


def _forget_at_once(unit: str = "episodes") -> ConstantRatio:
    """
    Forget the demonstrations at once: a share of 0 from the start of forging.

    This equals ``StepForgetting(at=0)`` in value and is represented as ``ConstantRatio(0.0)``.

    :param unit: What the progress counts: ``"episodes"`` (default) or ``"timesteps"``.
    :return: ``ConstantRatio(0.0, unit=unit)``.
    """
    return ConstantRatio(0.0, unit=unit)


#: Function names accepted by :func:`parse_demo_ratio` and the callables they stand for.
_FUNCTIONS: Dict[str, Callable[..., DemoRatioSchedule]] = {
    "constant": ConstantRatio,
    "linear": LinearForgetting,
    "exponential": ExponentialForgetting,
    "step": StepForgetting,
    "forget_at_once": _forget_at_once,
    "at_once": _forget_at_once,
}

_Literal = Union[int, float, str]


def _literal(node: ast.expr) -> _Literal:
    """
    Read a literal argument: a number (optionally signed) or a string.

    :param node: The argument's syntax node.
    :return: Its value.
    """
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, str)) and not isinstance(node.value, bool):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)) and isinstance(node.operand, ast.Constant):
        operand = node.operand.value
        if isinstance(operand, (int, float)) and not isinstance(operand, bool):
            return -operand if isinstance(node.op, ast.USub) else operand
    raise _InvalidDemoRatio(
        f"arguments must be literal numbers or quoted strings, got {ast.unparse(node)!r} "
        "(write unit='timesteps' with quotes, and no expressions, booleans or None)"
    )


def _signature(name: str) -> str:
    """
    Describe how a schedule function is called.

    :param name: A key of ``_FUNCTIONS``.
    :return: For example ``"linear(episodes, start=1.0, end=0.0, unit='episodes')"``.
    """
    params = []
    for param in inspect.signature(_FUNCTIONS[name]).parameters.values():
        params.append(param.name if param.default is inspect.Parameter.empty else f"{param.name}={param.default!r}")
    return f"{name}({', '.join(params)})"


def _parse_string(spec: str) -> DemoRatioSchedule:
    """
    Turn a string into a schedule without evaluating it.

    :param spec: A number, a function name, or a call of one with literal arguments.
    :return: The schedule.
    """
    text = spec.strip()
    if not text:
        raise _InvalidDemoRatio("the string is empty")
    try:
        tree = ast.parse(text, mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:
        raise _InvalidDemoRatio("the string could not be parsed as a number or a call such as 'linear(50)'") from exc
    node = tree.body

    if isinstance(node, (ast.Constant, ast.UnaryOp)):
        try:
            value = _literal(node)
        except _InvalidDemoRatio:
            value = None
        if isinstance(value, (int, float)):
            return ConstantRatio(value)
        raise _InvalidDemoRatio("expected a number or a call such as 'linear(50)'")

    args: List[_Literal] = []
    kwargs: Dict[str, _Literal] = {}
    if isinstance(node, ast.Name):
        func = node.id
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        func = node.func.id
        if any(isinstance(arg, ast.Starred) for arg in node.args) or any(kw.arg is None for kw in node.keywords):
            raise _InvalidDemoRatio("*args and **kwargs are not accepted; give the arguments one by one")
        args = [_literal(arg) for arg in node.args]
        for keyword in node.keywords:
            assert keyword.arg is not None
            kwargs[keyword.arg] = _literal(keyword.value)
    else:
        raise _InvalidDemoRatio("expected a number or a single call of a schedule function such as 'linear(50)'")

    name = func.lower()
    if name not in _FUNCTIONS:
        known = ", ".join(repr(known_name) for known_name in _FUNCTIONS)
        raise _InvalidDemoRatio(f"unknown schedule function {func!r}, expected one of {known}")
    factory = _FUNCTIONS[name]
    try:
        inspect.signature(factory).bind(*args, **kwargs)
    except TypeError as exc:
        raise _InvalidDemoRatio(f"wrong arguments for {name}(): {exc}; it is called as {_signature(name)}") from None
    return factory(*args, **kwargs)


def parse_demo_ratio(spec: Union[float, int, str, DemoRatioSchedule]) -> DemoRatioSchedule:
    """
    Build a demo ratio schedule from a schedule, a number or a string.

    Strings make it possible to give the schedule in hyperparameter files. They are read with
    :mod:`ast` and never evaluated. Accepted strings (function names are case-insensitive,
    whitespace is ignored, and every call may add ``unit='episodes'`` or ``unit='timesteps'``):

    - a number such as ``"0.5"``: :class:`ConstantRatio`
    - ``"constant(ratio)"``: :class:`ConstantRatio`
    - ``"linear(episodes, start=1.0, end=0.0)"``: :class:`LinearForgetting`
    - ``"exponential(half_life, floor=0.0, start=1.0)"``: :class:`ExponentialForgetting`
    - ``"step(at, before=1.0, after=0.0)"``: :class:`StepForgetting`
    - ``"forget_at_once"`` or ``"at_once"`` (with or without parentheses): ``ConstantRatio(0.0)``,
      i.e. no demonstrations from the start of forging (the same values as ``StepForgetting(at=0)``)

    Arguments may be positional or keyword and must be literal numbers, except ``unit``, a quoted string.
    The ``repr`` of every schedule is an accepted string that gives back an equal schedule.

    :param spec: A schedule (returned as is), a number in [0, 1] (a constant share) or a string as above.
    :return: The schedule.
    :raises ValueError: If ``spec`` or one of its parameters is invalid; the message names
        ``demo_ratio``, the bad value and the accepted forms.
    """
    if isinstance(spec, DemoRatioSchedule):
        return spec
    try:
        if isinstance(spec, str):
            return _parse_string(spec)
        if isinstance(spec, bool):
            raise _InvalidDemoRatio("booleans are not accepted, give a share between 0 and 1 such as 0.5 or a schedule")
        if isinstance(spec, numbers.Real):
            return ConstantRatio(spec)
        raise _InvalidDemoRatio(f"expected a number, a string or a DemoRatioSchedule, got {type(spec).__name__}")
    except _InvalidDemoRatio as exc:
        raise _InvalidDemoRatio(exc.detail, spec, has_spec=True) from None
