import math
import pickle
from typing import Any, Callable

import cloudpickle
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sb3_forger.forger.schedules import (
    ConstantRatio,
    DemoRatioSchedule,
    ExponentialForgetting,
    LinearForgetting,
    StepForgetting,
    parse_demo_ratio,
)

shares = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
durations = st.one_of(
    st.integers(min_value=1, max_value=10**9),
    st.floats(min_value=1e-6, max_value=1e12, allow_nan=False, allow_infinity=False),
)
points = st.one_of(
    st.integers(min_value=0, max_value=10**9),
    st.floats(min_value=0.0, max_value=1e12, allow_nan=False, allow_infinity=False),
)
units = st.sampled_from(["episodes", "timesteps"])
progress_values = st.floats(min_value=-10.0, max_value=1e13, allow_nan=False, allow_infinity=False)

constant_schedules = st.builds(ConstantRatio, shares, unit=units)
linear_schedules = st.builds(LinearForgetting, durations, start=shares, end=shares, unit=units)
exponential_schedules = st.builds(ExponentialForgetting, durations, floor=shares, start=shares, unit=units)
step_schedules = st.builds(StepForgetting, points, before=shares, after=shares, unit=units)
all_schedules = st.one_of(constant_schedules, linear_schedules, exponential_schedules, step_schedules)


def _forgetting(start: float, end: float, unit: str, kind: str, duration: float) -> DemoRatioSchedule:
    """A schedule whose share can only go down: ``end <= start``."""
    high, low = max(start, end), min(start, end)
    if kind == "linear":
        return LinearForgetting(duration, start=high, end=low, unit=unit)
    if kind == "exponential":
        return ExponentialForgetting(duration, floor=low, start=high, unit=unit)
    return StepForgetting(duration, before=high, after=low, unit=unit)


forgetting_schedules = st.builds(
    _forgetting, shares, shares, units, st.sampled_from(["linear", "exponential", "step"]), durations
)


# Values worked out by hand


@pytest.mark.parametrize(
    "progress, expected",
    [(0, 1.0), (10, 0.8), (25, 0.5), (49, 0.02), (50, 0.0), (51, 0.0), (1000, 0.0), (-5, 1.0)],
)
def test_linear_default(progress: float, expected: float) -> None:
    assert LinearForgetting(50)(progress) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("progress, expected", [(0, 0.8), (5, 0.5), (2.5, 0.65), (10, 0.2), (11, 0.2), (1e9, 0.2)])
def test_linear_start_end(progress: float, expected: float) -> None:
    assert LinearForgetting(10, start=0.8, end=0.2)(progress) == pytest.approx(expected, abs=1e-12)


def test_linear_increasing_share() -> None:
    schedule = LinearForgetting(4, start=0.0, end=1.0)
    assert [schedule(k) for k in range(6)] == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0]


def test_linear_endpoints_are_exact() -> None:
    schedule = LinearForgetting(3, start=0.9, end=0.3)
    assert schedule(0) == 0.9
    assert schedule(3) == 0.3
    assert schedule(3.5) == 0.3


@pytest.mark.parametrize("progress, expected", [(0, 1.0), (10, 0.5), (20, 0.25), (30, 0.125), (5, 2**-0.5), (-1, 1.0)])
def test_exponential_default(progress: float, expected: float) -> None:
    assert ExponentialForgetting(10)(progress) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("progress, expected", [(0, 1.0), (10, 0.6), (20, 0.4), (30, 0.3), (1e6, 0.2)])
def test_exponential_floor(progress: float, expected: float) -> None:
    assert ExponentialForgetting(10, floor=0.2)(progress) == pytest.approx(expected, abs=1e-12)


def test_exponential_start() -> None:
    schedule = ExponentialForgetting(4, floor=0.1, start=0.5)
    assert schedule(0) == 0.5
    assert schedule(4) == pytest.approx(0.3)
    assert schedule(8) == pytest.approx(0.2)
    assert schedule(1e12) == 0.1


@pytest.mark.parametrize("progress, expected", [(0, 1.0), (50, 1.0), (99, 1.0), (99.999, 1.0), (100, 0.0), (101, 0.0)])
def test_step_default(progress: float, expected: float) -> None:
    assert StepForgetting(100)(progress) == expected


def test_step_before_after() -> None:
    schedule = StepForgetting(3, before=0.7, after=0.25)
    assert [schedule(k) for k in range(5)] == [0.7, 0.7, 0.7, 0.25, 0.25]


def test_step_at_zero_is_after_from_the_start() -> None:
    schedule = StepForgetting(0, before=1.0, after=0.0)
    assert schedule(0) == 0.0
    assert schedule(1) == 0.0


@pytest.mark.parametrize("ratio", [0.0, 0.5, 1.0, 0.3])
def test_constant(ratio: float) -> None:
    schedule = ConstantRatio(ratio)
    assert [schedule(k) for k in (-1, 0, 1, 100, 10**9)] == [ratio] * 5


@pytest.mark.parametrize(
    "schedule",
    [
        ConstantRatio(1),
        LinearForgetting(4, start=1, end=0),
        ExponentialForgetting(2, floor=0, start=1),
        StepForgetting(1, 1, 0),
    ],
)
def test_values_are_python_floats(schedule: DemoRatioSchedule) -> None:
    for progress in (0, 1, 2, 3, 10, 2.5):
        assert type(schedule(progress)) is float


def test_parameters_are_exposed() -> None:
    linear = LinearForgetting(50, start=0.9, end=0.1, unit="timesteps")
    assert (linear.episodes, linear.start, linear.end, linear.unit) == (50.0, 0.9, 0.1, "timesteps")
    exponential = ExponentialForgetting(20, floor=0.05, start=0.75)
    assert (exponential.half_life, exponential.floor, exponential.start, exponential.unit) == (20.0, 0.05, 0.75, "episodes")
    step = StepForgetting(7, before=0.6, after=0.2)
    assert (step.at, step.before, step.after) == (7.0, 0.6, 0.2)
    assert ConstantRatio(0.25).ratio == 0.25


def test_parameters_are_read_only() -> None:
    schedule = LinearForgetting(50)
    with pytest.raises(AttributeError):
        schedule.episodes = 10  # type: ignore[misc]
    assert schedule == LinearForgetting(50)


def test_base_class_is_abstract() -> None:
    with pytest.raises(TypeError):
        DemoRatioSchedule()  # type: ignore[abstract]


# Unit selection


def test_value_uses_episodes_by_default() -> None:
    schedule = LinearForgetting(100)
    assert schedule.unit == "episodes"
    assert schedule.value(episodes=25, timesteps=10**6) == pytest.approx(0.75)
    assert schedule.value(episodes=0, timesteps=10**6) == 1.0
    assert schedule.value(25, 10**6) == pytest.approx(0.75)


def test_value_uses_timesteps_when_asked() -> None:
    schedule = LinearForgetting(1000, unit="timesteps")
    assert schedule.unit == "timesteps"
    assert schedule.value(episodes=10**6, timesteps=250) == pytest.approx(0.75)
    assert schedule.value(episodes=0, timesteps=2000) == 0.0


@pytest.mark.parametrize(
    "schedule, episodes, timesteps, expected",
    [
        (ExponentialForgetting(10), 10, 30, 0.5),
        (ExponentialForgetting(10, unit="timesteps"), 10, 30, 0.125),
        (StepForgetting(5), 4, 5, 1.0),
        (StepForgetting(5, unit="timesteps"), 4, 5, 0.0),
        (ConstantRatio(0.4, unit="timesteps"), 4, 5, 0.4),
    ],
)
def test_value_picks_the_counter(schedule: DemoRatioSchedule, episodes: int, timesteps: int, expected: float) -> None:
    assert schedule.value(episodes=episodes, timesteps=timesteps) == pytest.approx(expected)


def test_unit_is_normalised() -> None:
    assert LinearForgetting(5, unit=" TimeSteps ").unit == "timesteps"
    assert LinearForgetting(5, unit=" TimeSteps ") == LinearForgetting(5, unit="timesteps")


# Representation, equality and hashing


@pytest.mark.parametrize(
    "schedule, text",
    [
        (LinearForgetting(50), "linear(50, start=1.0, end=0.0, unit='episodes')"),
        (LinearForgetting(2.5, start=0.9, end=0.1, unit="timesteps"), "linear(2.5, start=0.9, end=0.1, unit='timesteps')"),
        (ExponentialForgetting(20, floor=0.05), "exponential(20, floor=0.05, start=1.0, unit='episodes')"),
        (StepForgetting(100), "step(100, before=1.0, after=0.0, unit='episodes')"),
        (StepForgetting(0, before=0.5, after=0.25), "step(0, before=0.5, after=0.25, unit='episodes')"),
        (ConstantRatio(0.5), "constant(0.5, unit='episodes')"),
        (ConstantRatio(1), "constant(1.0, unit='episodes')"),
    ],
)
def test_repr(schedule: DemoRatioSchedule, text: str) -> None:
    assert repr(schedule) == text
    assert parse_demo_ratio(text) == schedule


@given(all_schedules)
def test_repr_round_trip(schedule: DemoRatioSchedule) -> None:
    parsed = parse_demo_ratio(repr(schedule))
    assert type(parsed) is type(schedule)
    assert parsed == schedule
    assert hash(parsed) == hash(schedule)
    assert repr(parsed) == repr(schedule)
    for progress in (0, 1, 10, 1e6):
        assert parsed(progress) == schedule(progress)


def test_equality_and_hash() -> None:
    assert LinearForgetting(50) == LinearForgetting(50.0, start=1, end=0, unit="episodes")
    assert hash(LinearForgetting(50)) == hash(LinearForgetting(50.0, start=1, end=0))
    assert LinearForgetting(50) != LinearForgetting(51)
    assert LinearForgetting(50) != LinearForgetting(50, end=0.1)
    assert LinearForgetting(50) != LinearForgetting(50, unit="timesteps")
    assert ExponentialForgetting(10, floor=0.2) != ExponentialForgetting(10, floor=0.3)
    assert StepForgetting(3) != StepForgetting(3, after=0.5)
    assert ConstantRatio(0.5) != ConstantRatio(0.25)
    # Same parameters, different classes
    assert StepForgetting(50, before=1.0, after=0.0) != LinearForgetting(50, start=1.0, end=0.0)
    assert ExponentialForgetting(50, 0.0, 1.0) != LinearForgetting(50, 1.0, 0.0)
    assert ConstantRatio(0.5) != 0.5
    assert len({LinearForgetting(50), LinearForgetting(50.0), ConstantRatio(0.5), ConstantRatio(0.5)}) == 2


# Parsing


@pytest.mark.parametrize(
    "text, expected",
    [
        ("constant(0.5)", ConstantRatio(0.5)),
        ("constant(ratio=0.25)", ConstantRatio(0.25)),
        ("0.5", ConstantRatio(0.5)),
        ("1", ConstantRatio(1.0)),
        ("0", ConstantRatio(0.0)),
        (".25", ConstantRatio(0.25)),
        ("+0.5", ConstantRatio(0.5)),
        ("linear(50)", LinearForgetting(50)),
        ("linear(50,)", LinearForgetting(50)),
        ("linear(50, start=1.0, end=0.1)", LinearForgetting(50, start=1.0, end=0.1)),
        ("linear(50, 0.9, 0.2)", LinearForgetting(50, start=0.9, end=0.2)),
        ("linear(episodes=50)", LinearForgetting(50)),
        ("linear(1e4, unit='timesteps')", LinearForgetting(10000, unit="timesteps")),
        ('linear(50, unit="timesteps")', LinearForgetting(50, unit="timesteps")),
        ("exponential(20, floor=0.05)", ExponentialForgetting(20, floor=0.05)),
        ("exponential(half_life=20, floor=0.05, start=0.8)", ExponentialForgetting(20, floor=0.05, start=0.8)),
        ("exponential(20, unit='timesteps')", ExponentialForgetting(20, unit="timesteps")),
        ("step(100, before=1.0, after=0.0)", StepForgetting(100)),
        ("step(at=10, after=0.3)", StepForgetting(10, after=0.3)),
        ("step(0)", StepForgetting(0)),
        ("forget_at_once", ConstantRatio(0.0)),
        ("at_once", ConstantRatio(0.0)),
        ("forget_at_once()", ConstantRatio(0.0)),
        ("at_once(unit='timesteps')", ConstantRatio(0.0, unit="timesteps")),
        ("constant(0.5, unit='timesteps')", ConstantRatio(0.5, unit="timesteps")),
    ],
)
def test_parse_string_forms(text: str, expected: DemoRatioSchedule) -> None:
    parsed = parse_demo_ratio(text)
    assert type(parsed) is type(expected)
    assert parsed == expected


@pytest.mark.parametrize(
    "text",
    ["  linear(50, end=0.1)  ", "LINEAR(50, end=0.1)", "Linear ( 50 ,end = 0.1 )", "\tlinear(\n 50,\n end=0.1\n)\n"],
)
def test_parse_tolerates_whitespace_and_case(text: str) -> None:
    assert parse_demo_ratio(text) == LinearForgetting(50, end=0.1)


@pytest.mark.parametrize("text", ["Forget_At_Once", " AT_ONCE ", "At_Once()"])
def test_parse_at_once_case(text: str) -> None:
    assert parse_demo_ratio(text) == ConstantRatio(0.0)


def test_forget_at_once_matches_step_at_zero() -> None:
    at_once = parse_demo_ratio("forget_at_once")
    step = StepForgetting(at=0)
    for episodes in (0, 1, 5, 1000):
        assert at_once.value(episodes=episodes, timesteps=episodes * 200) == step.value(episodes, episodes * 200) == 0.0


@pytest.mark.parametrize(
    "schedule",
    [ConstantRatio(0.5), LinearForgetting(50), ExponentialForgetting(3), StepForgetting(2)],
)
def test_parse_returns_schedules_as_is(schedule: DemoRatioSchedule) -> None:
    assert parse_demo_ratio(schedule) is schedule


@pytest.mark.parametrize("number, expected", [(0.5, 0.5), (1, 1.0), (0, 0.0), (np.float64(0.25), 0.25), (np.int64(1), 1.0)])
def test_parse_numbers(number: Any, expected: float) -> None:
    schedule = parse_demo_ratio(number)
    assert schedule == ConstantRatio(expected)
    assert schedule(123) == expected
    assert type(schedule(123)) is float


# Pickling


@pytest.mark.parametrize(
    "schedule",
    [
        ConstantRatio(0.5, unit="timesteps"),
        LinearForgetting(50, start=0.9, end=0.1),
        ExponentialForgetting(20, floor=0.05, unit="timesteps"),
        StepForgetting(100, before=0.8, after=0.2),
        parse_demo_ratio("at_once"),
    ],
)
@pytest.mark.parametrize("module", [pickle, cloudpickle], ids=["pickle", "cloudpickle"])
def test_pickle(schedule: DemoRatioSchedule, module: Any) -> None:
    restored = module.loads(module.dumps(schedule))
    assert type(restored) is type(schedule)
    assert restored == schedule
    assert restored.unit == schedule.unit
    for progress in (0, 10, 25, 99, 100, 10**6):
        assert restored(progress) == schedule(progress)
        assert restored.value(progress, 3 * progress) == schedule.value(progress, 3 * progress)


# Properties


@given(forgetting_schedules, points, points)
def test_forgetting_is_non_increasing(schedule: DemoRatioSchedule, a: float, b: float) -> None:
    early, late = min(a, b), max(a, b)
    assert schedule(late) <= schedule(early)


@given(forgetting_schedules, st.lists(progress_values, min_size=2, max_size=20))
def test_forgetting_is_non_increasing_along_a_run(schedule: DemoRatioSchedule, progress: list) -> None:
    values = [schedule(k) for k in sorted(progress)]
    assert all(later <= earlier for earlier, later in zip(values, values[1:]))


@given(all_schedules, progress_values)
def test_values_are_shares_between_the_endpoints(schedule: DemoRatioSchedule, progress: float) -> None:
    value = schedule(progress)
    assert 0.0 <= value <= 1.0
    if isinstance(schedule, LinearForgetting):
        assert min(schedule.start, schedule.end) <= value <= max(schedule.start, schedule.end)
    elif isinstance(schedule, ExponentialForgetting):
        assert min(schedule.start, schedule.floor) <= value <= max(schedule.start, schedule.floor)
    elif isinstance(schedule, StepForgetting):
        assert value in (schedule.before, schedule.after)
    else:
        assert isinstance(schedule, ConstantRatio)
        assert value == schedule.ratio


@given(st.one_of(linear_schedules, exponential_schedules), st.floats(max_value=0.0, allow_nan=False, allow_infinity=False))
def test_start_value_at_and_before_zero(schedule: Any, progress: float) -> None:
    assert schedule(progress) == schedule.start


@given(linear_schedules, st.floats(min_value=1.0, max_value=1e6))
def test_linear_reaches_end(schedule: LinearForgetting, factor: float) -> None:
    assert schedule(schedule.episodes * factor) == schedule.end


@given(durations, shares, shares)
def test_exponential_half_life(half_life: float, floor: float, start: float) -> None:
    schedule = ExponentialForgetting(half_life, floor=floor, start=start)
    assert math.isclose(schedule(half_life), (floor + start) / 2, abs_tol=1e-12)


# Invalid input


_bad_constructions = {
    "ratio above 1": lambda: ConstantRatio(1.5),
    "ratio below 0": lambda: ConstantRatio(-0.1),
    "ratio nan": lambda: ConstantRatio(float("nan")),
    "ratio bool": lambda: ConstantRatio(True),
    "ratio string": lambda: ConstantRatio("0.5"),  # type: ignore[arg-type]
    "ratio none": lambda: ConstantRatio(None),  # type: ignore[arg-type]
    "linear zero episodes": lambda: LinearForgetting(0),
    "linear negative episodes": lambda: LinearForgetting(-10),
    "linear infinite episodes": lambda: LinearForgetting(float("inf")),
    "linear bool episodes": lambda: LinearForgetting(True),
    "linear start above 1": lambda: LinearForgetting(10, start=1.1),
    "linear end below 0": lambda: LinearForgetting(10, end=-0.5),
    "linear bool end": lambda: LinearForgetting(10, end=False),
    "linear unknown unit": lambda: LinearForgetting(10, unit="steps"),
    "linear unit not a string": lambda: LinearForgetting(10, unit=1),  # type: ignore[arg-type]
    "exponential zero half_life": lambda: ExponentialForgetting(0),
    "exponential negative half_life": lambda: ExponentialForgetting(-1.0),
    "exponential floor above 1": lambda: ExponentialForgetting(10, floor=2),
    "exponential start below 0": lambda: ExponentialForgetting(10, start=-1),
    "exponential unknown unit": lambda: ExponentialForgetting(10, unit="hours"),
    "step negative at": lambda: StepForgetting(-1),
    "step nan at": lambda: StepForgetting(float("nan")),
    "step before above 1": lambda: StepForgetting(5, before=1.5),
    "step after below 0": lambda: StepForgetting(5, after=-0.1),
    "step unknown unit": lambda: StepForgetting(5, unit=""),
    "constant unknown unit": lambda: ConstantRatio(0.5, unit="epochs"),
}


@pytest.mark.parametrize("make", list(_bad_constructions.values()), ids=list(_bad_constructions))
def test_bad_construction_raises(make: Callable[[], Any]) -> None:
    with pytest.raises(ValueError, match="demo_ratio") as info:
        make()
    assert "Accepted forms" in str(info.value)


@pytest.mark.parametrize(
    "make, parameter, shown",
    [
        (lambda: ConstantRatio(1.5), "`ratio`", "1.5"),
        (lambda: LinearForgetting(-10), "`episodes`", "-10"),
        (lambda: LinearForgetting(10, end=-0.5), "`end`", "-0.5"),
        (lambda: ExponentialForgetting(0), "`half_life`", "0"),
        (lambda: ExponentialForgetting(10, floor=2), "`floor`", "2"),
        (lambda: StepForgetting(-3), "`at`", "-3"),
        (lambda: StepForgetting(5, before=1.25), "`before`", "1.25"),
        (lambda: LinearForgetting(10, unit="steps"), "`unit`", "'steps'"),
        (lambda: ConstantRatio(True), "`ratio`", "True"),
    ],
)
def test_bad_construction_message(make: Callable[[], Any], parameter: str, shown: str) -> None:
    with pytest.raises(ValueError) as info:
        make()
    message = str(info.value)
    assert message.startswith("Invalid demo_ratio")
    assert parameter in message
    assert f"got {shown}" in message
    for form in ("linear(episodes", "exponential(half_life", "step(at", "constant(ratio)", "forget_at_once", "unit="):
        assert form in message


_bad_specs = [
    "",
    "   ",
    "linear(",
    "linear)50(",
    "linear()",
    "linear",
    "linear(50, foo=1)",
    "linear(50, 1.0, 0.0, 'episodes', 1)",
    "linear(50, episodes=20)",
    "linear(end=0.1, 50)",
    "linear(50, start==1.0)",
    "linear(0)",
    "linear(-5)",
    "linear(50, start=1.5)",
    "linear(50, end=-0.1)",
    "linear(50, unit='weeks')",
    "linear(50, unit=timesteps)",
    "linear(50, unit=1)",
    "linear(50, start=True)",
    "linear(50, start=None)",
    "linear('50')",
    "linear(25 * 2)",
    "linear(*[50])",
    "linear(**{'episodes': 50})",
    "linear(50)(10)",
    "linear(1e999)",
    "linear(1" + "0" * 400 + ")",
    "exponential(0)",
    "exponential(20, floor=1.5)",
    "exponential()",
    "exponential(20, end=0.1)",
    "step(-1)",
    "step(10, after=2)",
    "step()",
    "step(10, start=0.5)",
    "constant()",
    "constant(2)",
    "constant(0.5, 0.5)",
    "forget_at_once(1)",
    "at_once(0.5)",
    "forget_at_once(unit='days')",
    "cosine(50)",
    "foo",
    "nan",
    "inf",
    "1.5",
    "-0.5",
    "1e999",
    "True",
    "None",
    "'linear(50)'",
    "[0.5]",
    "0.5, 0.5",
    "linear(50); import os",
    "__import__('os').system('true')",
    "os.linear(50)",
    "lambda: 0.5",
    "0.5j",
    "x = linear(50)",
]


@pytest.mark.parametrize("spec", _bad_specs)
def test_bad_string_raises(spec: str) -> None:
    with pytest.raises(ValueError, match="demo_ratio") as info:
        parse_demo_ratio(spec)
    message = str(info.value)
    assert repr(spec) in message
    assert "linear(episodes, start=1.0, end=0.0)" in message


@pytest.mark.parametrize(
    "spec", [True, False, None, [0.5], (0.5,), {"ratio": 0.5}, 0.5j, 1.5, -0.1, float("nan"), np.bool_(True)]
)
def test_bad_value_raises(spec: Any) -> None:
    with pytest.raises(ValueError, match="demo_ratio"):
        parse_demo_ratio(spec)


@pytest.mark.parametrize("make", [lambda: parse_demo_ratio("linear(0)"), lambda: ConstantRatio(2.0)])
@pytest.mark.parametrize("module", [pickle, cloudpickle], ids=["pickle", "cloudpickle"])
def test_errors_are_plain_picklable_value_errors(make: Callable[[], Any], module: Any) -> None:
    with pytest.raises(ValueError) as info:
        make()
    assert type(info.value) is ValueError
    restored = module.loads(module.dumps(info.value))
    assert type(restored) is ValueError and str(restored) == str(info.value)


@pytest.mark.parametrize(
    "spec, fragment",
    [
        ("linear()", "missing a required argument: 'episodes'"),
        ("linear(50, foo=1)", "unexpected keyword argument 'foo'"),
        ("linear(50, foo=1)", "linear(episodes, start=1.0, end=0.0, unit='episodes')"),
        ("cosine(50)", "unknown schedule function 'cosine'"),
        ("linear(0)", "`episodes`"),
        ("step(-1)", "`at`"),
        ("exponential(20, floor=1.5)", "`floor`"),
        ("linear(50, unit='weeks')", "'weeks'"),
        ("linear(50, unit=timesteps)", "quotes"),
        ("linear(end=0.1, 50)", "follows a keyword argument"),
        ("linear(", "could not be parsed"),
        ("1.5", "got 1.5"),
    ],
)
def test_bad_string_message(spec: str, fragment: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_demo_ratio(spec)
    assert fragment in str(info.value)
