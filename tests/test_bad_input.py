"""Property-based checks of the input parsers and config validators: any input either gives a valid
value or a one-line ValueError naming it, never another exception."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from resloco.cli import _floats, _positive, main
from resloco.control.mpc import MPCConfig
from resloco.sim.randomize import RandomizationRanges
from resloco.sim.world import MAX_PUSH_FORCE, Push, WorldConfig

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6).map(float))
texts = st.one_of(st.text(max_size=30), st.lists(numbers, max_size=6).map(lambda v: ",".join(map(str, v))))


def _one_line(e: Exception) -> None:
    assert "\n" not in str(e) and str(e)


@settings(max_examples=300, deadline=None)
@given(texts, st.integers(1, 5))
def test_number_lists_parse_or_fail_in_one_line(text, n):
    try:
        vals = _floats(text, n, "--cmd")
    except ValueError as e:
        _one_line(e)
        assert "--cmd" in str(e)
        return
    assert len(vals) == n and all(math.isfinite(v) for v in vals)


@settings(max_examples=300, deadline=None)
@given(texts)
def test_positive_numbers_parse_or_fail_in_one_line(text):
    try:
        v = _positive(text, "--duration")
    except ValueError as e:
        _one_line(e)
        assert "--duration" in str(e)
        return
    assert math.isfinite(v) and v > 0


@settings(max_examples=300, deadline=None)
@given(texts)
def test_pushes_parse_or_fail_in_one_line(text):
    try:
        p = Push.parse(text)
    except ValueError as e:
        _one_line(e)
        return
    assert math.isfinite(p.time) and p.duration > 0 and math.hypot(*p.force) <= MAX_PUSH_FORCE


@settings(max_examples=200, deadline=None)
@given(numbers, numbers, st.tuples(numbers, numbers, numbers))
def test_world_configs_validate_in_one_line(friction, payload, com):
    try:
        WorldConfig(friction=friction, payload_mass=payload, com_offset=com)
    except ValueError as e:
        _one_line(e)


@settings(max_examples=200, deadline=None)
@given(st.tuples(numbers, numbers), st.tuples(numbers, numbers))
def test_randomisation_ranges_validate_in_one_line(friction, payload):
    try:
        RandomizationRanges(friction=friction, payload_mass=payload)
    except ValueError as e:
        _one_line(e)


@settings(max_examples=200, deadline=None)
@given(numbers, numbers)
def test_mpc_weights_validate_in_one_line(wp, wu):
    try:
        MPCConfig(w_p=wp, w_u=wu)
    except ValueError as e:
        _one_line(e)


@pytest.mark.parametrize("argv", [
    ["run", "--duration", "inf"], ["run", "--duration", "nan"], ["train", "--lr", "inf"],
    ["train", "--gamma", "nan"], ["experiment", "robustness", "--push-force", "inf"],
    ["experiment", "robustness", "--payload", "nan"], ["soak", "--duration", "inf"],
])
def test_non_finite_flags_exit_2_in_one_line(argv, capsys, tmp_path):
    code = main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "inf" in err or "nan" in err
