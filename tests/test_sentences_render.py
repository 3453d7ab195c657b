"""A sentence rendered through its kind's '%' template is the line its fields give one by one;
the checksum is pynmea2's on the same text."""

from __future__ import annotations

import math

import numpy as np
import pynmea2
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trinav.core.sentences import (
    SPECS,
    STANDARD_SPECS,
    SentenceError,
    _render_each,
    _render_fields,
    checksum,
    frame,
)

SPEC_LIST = [(f"PTNV{spec.suffix}", spec) for spec in SPECS.values()] + [
    (f"IN{spec.formatter}", spec) for spec in STANDARD_SPECS.values()
]

# the values a field meets: absent, numbers of every sign and size with the edges of the
# fixed-decimals rule (negative zero, what rounds to it, non-finite), integers, flags, numpy
# scalars, and text (a parsed field rendered back, or a number field given text)
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(min_value=-0.01, max_value=0.01),
    st.sampled_from([-0.0, 0.0, -0.0049999, -0.005, -0.00049, -0.0004999, 0.005, 0.0005, 359.9996, -1e-300]),
    st.floats(min_value=-1e6, max_value=1e6).map(np.float64),
)
VALUES = st.one_of(
    st.none(),
    NUMBERS,
    st.integers(min_value=-(10**12), max_value=10**12),
    st.booleans(),
    st.text(alphabet="0123456789.-AVNnaif%, ", max_size=8),
)


def _outcome(render, *args):
    """The line, or the type of the error raised."""
    try:
        return render(*args)
    except (ValueError, TypeError, OverflowError, OSError, SentenceError) as err:
        return type(err)


def _each_framed(address: str, plan, values) -> str:
    line = frame(_render_each(address, plan, values))
    if len(line) > 82:
        raise SentenceError(line)
    return line


@settings(max_examples=3000, deadline=None)
@given(st.sampled_from(SPEC_LIST), st.data())
def test_template_line_is_the_fields_one_by_one(named, data) -> None:
    address, spec = named
    values = data.draw(st.lists(VALUES, min_size=len(spec.fields), max_size=len(spec.fields)))
    assert _outcome(_render_fields, address, spec.plan, values) == _outcome(
        _each_framed, address, spec.plan, values
    )


@pytest.mark.parametrize(
    "values",
    [
        # negative zeros and what rounds to them: '0.00', '0.000', never '-0.00'
        ["100000.25", 1, 24, -0.0, -0.004, -0.0004, -0.0, 0.5, -0.001, -0.0001, "A"],
        # a negative that is not zero keeps its sign; non-finite numbers are empty fields
        ["100000.25", 1, 24, -0.5, math.nan, math.inf, -math.inf, -0.01, -0.006, -0.0006, "D"],
        # text in number fields renders as it is (a parsed line rendered back)
        ["100000.25", "1", "24", "12.35", "-0.00", "", None, None, None, "nan", "V"],
    ],
)
def test_template_edges_of_the_fixed_decimals_rule(values) -> None:
    spec = SPECS["TNVA"]
    line = _render_fields("PTNVA", spec.plan, values)
    assert line == _each_framed("PTNVA", spec.plan, values)
    assert spec.render_row("PTNVA", values) == line


def test_template_edges_golden() -> None:
    spec = SPECS["TNVA"]
    row = ["100000.25", 1, 24, -0.0, -0.004, -0.0004, -0.0, 0.5, -0.001, -0.0001, "A"]
    golden = "$PTNVA,100000.25,1,24,0.00,0.00,0.000,0.00,0.50,0.00,0.000,A*"
    assert spec.render_row("PTNVA", row).startswith(golden)
    row = ["100000.25", 1, 24, -0.5, math.nan, math.inf, -math.inf, -0.01, -0.006, -0.0006, "D"]
    assert spec.render_row("PTNVA", row).startswith("$PTNVA,100000.25,1,24,-0.50,,,,-0.01,-0.01,-0.001,D*")


@settings(max_examples=2000, deadline=None)
@given(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=300))
def test_checksum_is_pynmea2s(body: str) -> None:
    expected = pynmea2.NMEASentence.checksum(body)
    assert checksum(body) == expected
    assert checksum(body.encode("ascii")) == expected
