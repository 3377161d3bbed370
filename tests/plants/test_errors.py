"""The shared checks: numbers and unknown keys, one message each."""

import math

import pytest

from lanebench.plants.errors import ConfigError, check_keys, check_number


def test_check_number_and_check_keys_name_the_field_and_the_rule():
    assert check_number("dt", 1) == 1.0 and isinstance(check_number("dt", 1), float)
    for value, sign in ((0.0, "positive"), (-1e-9, "non-negative"), (math.nan, ""), (math.inf, "positive"),
                        (True, ""), ("1", "")):
        with pytest.raises(ConfigError, match=f"must be a {sign + ' ' if sign else ''}finite number") as info:
            check_number("trigger.rate_hz", value, sign)
        assert info.value.field == "trigger.rate_hz"
    assert check_number("eps", 0.0, "non-negative") == 0.0
    with pytest.raises(ConfigError, match=r"\[Hz\]"):
        check_number("rate_hz", -2, "positive", "Hz")
    check_keys({"a": 1}, ("a", "b"))
    with pytest.raises(ConfigError, match=r"unknown key of lqr \(did you mean 'knots'\?\); known: Q, knots") as info:
        check_keys({"knot": 3}, ("Q", "knots"), "controllers[0].", "lqr")
    assert info.value.field == "controllers[0].knot" and info.value.value == 3
