"""Property-based checks of the input parsers and config validators: any input either gives a valid
value or a one-line ValueError naming it, never another exception."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from resloco.cli import UsageError, main, parse
from resloco.cli.args import parse_floats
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
        vals = parse_floats(text, n, "--cmd")
    except ValueError as e:
        _one_line(e)
        assert "--cmd" in str(e)
        return
    assert len(vals) == n and all(math.isfinite(v) for v in vals)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(["--duration", "--cmd", "--payload-pos", "--friction", "--push", "--ctl.mpc.w-p"]), texts)
def test_command_lines_parse_or_fail_in_one_line(flag, text):
    """Any value of a flag either parses into a valid config or raises one UsageError / ValueError line."""
    try:
        parse(["run", flag, text])
    except (UsageError, ValueError) as e:
        _one_line(e)


def test_comma_vectors_take_negative_numbers_and_pushes_repeat():
    _, a = parse(["run", "--payload-pos", "-0.15,0,0.05", "--cmd", "-0.5,0.2,-1", "--push", "4,0,60,0,0.1",
                  "--push", "5.5,-40,0,0,0.2"])
    assert a.payload_pos == (-0.15, 0.0, 0.05) and a.cmd == (-0.5, 0.2, -1.0)
    assert a.push == ((4.0, 0.0, 60.0, 0.0, 0.1), (5.5, -40.0, 0.0, 0.0, 0.2))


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
    ["run", "--duration", "inf"], ["run", "--duration", "nan"], ["train", "--ppo.learning-rate", "inf"],
    ["train", "--ppo.gamma", "nan"], ["experiment", "robustness", "--push-force", "inf"],
    ["experiment", "robustness", "--payload", "nan"], ["soak", "--duration", "inf"],
])
def test_non_finite_flags_exit_2_in_one_line(argv, capsys, tmp_path):
    code = main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "inf" in err or "nan" in err
