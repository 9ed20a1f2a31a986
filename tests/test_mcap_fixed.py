"""The display numbers of /mavhealth/loe and /mavhealth/state: mavhealth.sinks.mcap.encode.fixed and the C
printer (mavhealth/sinks/mcap/_fixed.c) must give exactly the string ``'%.6f'`` gives (the conversion they
replaced for speed), and the encoder's messages the bytes the printf template made."""

from __future__ import annotations

import json
import math
import random
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavhealth.events import Estimate
from mavhealth.filters import compiled
from mavhealth.sinks import McapLimits
from mavhealth.sinks.mcap import STATE_FIELDS
from mavhealth.sinks.mcap.encode import C_PRINTER, FIXED_FAST_LIMIT, EventEncoder, FixedLayout, fixed
from mavhealth.sinks.mcap.sanitise import Counts

_HEAD = b',"v":'
_OPEN = b'{"timestamp":{"sec":0,"nsec":0}' + _HEAD


def _printf(v) -> str:
    return "%.6f" % v  # noqa: UP031 - the reference


def _c_fixed(v) -> str:
    """One number printed by the C printer (its message of one value, unwrapped)."""
    assert C_PRINTER is not None
    out = C_PRINTER((_HEAD,), 0, 0, (v,), b"")
    assert out.startswith(_OPEN) and out.endswith(b"}")
    return out[len(_OPEN):-1].decode()


def _printers():
    """Python's fixed(), and the C printer where it is built (test_the_c_printer_is_built says when)."""
    return [fixed] + ([_c_fixed] if C_PRINTER is not None else [])


def test_the_c_printer_is_built_with_the_filter_core():
    """The same build makes both C extensions: where the filter core is there, the printer must be too
    (else the recording silently runs its slower Python)."""
    if compiled.available():
        assert C_PRINTER is not None, "mavhealth.sinks.mcap._fixed is not built: `pip install -e .` (make)"


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_any_float_as_printf(v):
    for printer in _printers():
        assert printer(v) == _printf(v)


@given(st.floats(-FIXED_FAST_LIMIT * 1.01, FIXED_FAST_LIMIT * 1.01))
def test_floats_of_the_fast_range_as_printf(v):
    for printer in _printers():
        assert printer(v) == _printf(v)


@pytest.mark.parametrize("printer", _printers(), ids=lambda p: p.__name__)
def test_ties_near_ties_signs_and_ends(printer):
    """Halves of the last digit, the doubles either side of them, dyadic values that are exact ties
    (1/128 = 0.0078125), negative zero and tiny negatives (printed -0.000000), the fast range's ends."""
    rnd = random.Random(7)
    values = [0.0, -0.0, 1e-9, -1e-9, 5e-7, -5e-7, 1 / 128, -1 / 128, 3 / 128, 0.5, -2.5e-6,
              FIXED_FAST_LIMIT, -FIXED_FAST_LIMIT, math.nextafter(FIXED_FAST_LIMIT, 0.0),
              math.nextafter(-FIXED_FAST_LIMIT, 0.0), 1e300, -1e-300, math.nan, math.inf, -math.inf]
    for _ in range(20_000):
        tie = (rnd.randint(-8_192_000_000, 8_192_000_000) + 0.5) / 1e6
        values += [tie, math.nextafter(tie, math.inf), math.nextafter(tie, -math.inf),
                   rnd.randint(-2**20, 2**20) / 2 ** rnd.randint(0, 30),
                   struct.unpack("<d", struct.pack("<Q", rnd.getrandbits(64)))[0]]
    mismatched = [v for v in values if printer(v) != _printf(v)]
    assert mismatched == []


def test_numbers_that_are_not_floats():
    """What '%.6f' takes the encoder takes: ints, bools, numpy scalars; and what it refuses it refuses."""
    import numpy as np

    for v in (0, 7, -3, True, np.float64(0.1234565), np.float32(0.25), np.int64(-4), 2**53 + 1):
        for printer in _printers():
            assert printer(v) == _printf(v)
    for bad in (1j, 10**400, "0.5", None):
        for f in (*_printers(), _printf):
            try:
                f(bad)
            except (TypeError, OverflowError):
                continue
            raise AssertionError(f"{f.__name__}({bad!r}) did not refuse it")


def _printf_message(keys, sec, nsec, values, tail=""):
    """The template the encoder used before FixedLayout, as it was."""
    body = ",".join(json.dumps(k) + ":%.6f" for k in keys)
    template = '{"timestamp":{"sec":%d,"nsec":%d},' + body + ("," + tail if tail else "") + "}"
    return template % (sec, nsec, *values)


def test_layout_is_the_printf_template():
    rnd = random.Random(3)
    layout, python = FixedLayout(STATE_FIELDS), FixedLayout(STATE_FIELDS, use_c=False)
    for _ in range(2_000):
        values = tuple(rnd.uniform(-300.0, 300.0) for _ in STATE_FIELDS)
        sec, nsec = rnd.randint(0, 10**6), rnd.randint(0, 999_999_999)
        want = _printf_message(STATE_FIELDS, sec, nsec, values)
        assert layout.message(sec, nsec, values) == want
        assert layout.encoded(sec, nsec, values) == python.encoded(sec, nsec, values) == want.encode()
    want = _printf_message(STATE_FIELDS, 1, 2, values, '"a":true')
    assert layout.message(1, 2, values, '"a":true') == want
    tail = b'"a":true'
    assert layout.encoded(1, 2, values, tail) == python.encoded(1, 2, values, tail) == want.encode()


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True) | st.floats(-10.0, 10.0), max_size=40),
       st.integers(0, 2**63 - 1), st.integers(0, 999_999_999), st.sampled_from(["", '"a":true', '"é":"x"']),
       st.sampled_from(["", "k", "ünï", "a\"b"]))
def test_c_messages_are_the_python_messages(values, sec, nsec, tail, key):
    """Any count of values, any doubles (NaN, inf, the slow path's long numbers — past the C printer's
    first buffer — and the fast range's), any time, non-ASCII keys and tails: the same bytes."""
    keys = tuple(f"{key}{i}" for i in range(len(values)))
    fast, python = FixedLayout(keys), FixedLayout(keys, use_c=False)
    want = python.message(sec, nsec, tuple(values), tail).encode()
    assert fast.encoded(sec, nsec, tuple(values), tail.encode()) == want
    assert python.encoded(sec, nsec, tuple(values), tail.encode()) == want
    if C_PRINTER is not None:  # a list as a tuple (FixedLayout is typed for tuples: the compiled one checks)
        heads = tuple(("," + json.dumps(k) + ":").encode() for k in keys)
        assert C_PRINTER(heads, sec, nsec, values, tail.encode()) == want


def test_c_printer_refuses_what_it_cannot_print():
    """Wrong counts and types are errors naming what was wrong, never a short or garbled message."""
    if C_PRINTER is None:
        pytest.skip("the C printer is not built")
    with pytest.raises(ValueError, match="2 values expected, got 1"):
        C_PRINTER((_HEAD, _HEAD), 0, 0, (1.0,), b"")
    with pytest.raises(TypeError, match="heads"):
        C_PRINTER(("str",), 0, 0, (1.0,), b"")
    with pytest.raises(TypeError, match="tail"):
        C_PRINTER((_HEAD,), 0, 0, (1.0,), "")
    with pytest.raises(TypeError, match="values"):
        C_PRINTER((_HEAD,), 0, 0, iter([1.0]), b"")
    with pytest.raises(TypeError, match="sec"):
        C_PRINTER((_HEAD,), 0.5, 0, (1.0,), b"")
    with pytest.raises(OverflowError):
        C_PRINTER((_HEAD,), 2**64, 0, (1.0,), b"")
    with pytest.raises(TypeError, match="sec"):
        C_PRINTER((_HEAD,), True, 0, (1.0,), b"")  # str(True) is not a number
    with pytest.raises(TypeError):
        C_PRINTER((_HEAD,), 0, 0, (1.0,))


def test_c_printer_reads_a_list_as_it_was_handed_over():
    """A value's __float__ that empties the list it is in: the C printer prints the list as it was when
    called (it takes a copy), and does not read freed memory."""
    if C_PRINTER is None:
        pytest.skip("the C printer is not built")
    values: list = []

    class Emptying:
        def __float__(self):
            values.clear()
            return 0.5

    values += [Emptying(), 0.25, 0.125]
    assert C_PRINTER((_HEAD,) * 3, 0, 0, values, b"") == \
        b'{"timestamp":{"sec":0,"nsec":0},"v":0.500000,"v":0.250000,"v":0.125000}'
    assert values == []


def test_estimate_messages_are_the_printf_template():
    """The common step (every motor judged in flight, finite numbers): the bytes of both messages."""
    rnd = random.Random(5)
    enc = EventEncoder(4, McapLimits(), Counts(), "test")
    keys = [*(f"loe{i}" for i in range(1, 5)), *(f"loe{i}_std" for i in range(1, 5)),
            *(f"loe{i}_step" for i in range(1, 5)), "adapt", "nis"]
    for k in range(500):
        loe = tuple(rnd.random() for _ in range(4))
        std = tuple(rnd.random() * 0.1 for _ in range(4))
        step = tuple(rnd.random() for _ in range(4))
        state = tuple(rnd.gauss(0.0, 50.0) for _ in STATE_FIELDS)
        gate = "airborne" if k > 0 else "ground"
        e = Estimate(10.0 + k * 0.02, loe, std, rnd.random() * 3, gate, state, rnd.random() * 40,
                     k % 7 == 0, "steady" if k % 3 else "fast", step)
        ns, loe_msg, state_msg = enc.estimate(e)
        sec, nsec = divmod(ns, 10**9)
        tail = (f'"gate":"{gate}","gate_code":{ {"ground": 1, "airborne": 2}[gate]},'
                f'"degraded":{"true" if e.degraded else "false"},"basis":"{e.basis}",'
                + ",".join(f'"loe{i}_judged":true' for i in range(1, 5)))
        if k > 0:  # the first (on the ground) is not judged in flight yet: the json path
            assert loe_msg.decode() == _printf_message(keys, sec, nsec, (*loe, *std, *step, e.adapt, e.nis),
                                                       tail)
        assert state_msg.decode() == _printf_message(STATE_FIELDS, sec, nsec, state)


def test_steps_with_motors_not_judged_are_the_json_paths_values_in_its_order():
    """A step with motors not judged (every step on the ground) takes a fixed layout of its own: the
    members the json path writes, in its order, with the same values once parsed — the numbers a motor
    not judged has are left out, its loeN_judged false and loeN_not_judged why; a non-finite value it
    keeps sends the step to the json path, which leaves that value out and counts it."""
    from mavhealth.events import NOT_JUDGED_FLOOR, NOT_JUDGED_LOST, NOT_JUDGED_SETTLING
    from mavhealth.sinks.summary.builder import NOT_JUDGED_NOT_YET

    rnd = random.Random(11)
    counts = Counts()
    enc = EventEncoder(4, McapLimits(), counts, "test")
    choices = ("", "", NOT_JUDGED_FLOOR, NOT_JUDGED_LOST, NOT_JUDGED_SETTLING, "a reason of its own é")
    omitted = 0
    flown = [False] * 4  # judged in flight once: before, a motor is "not judged in flight yet"
    for k in range(1_500):
        reasons = tuple(rnd.choice(choices) for _ in range(4))
        if not any(reasons):
            reasons = (NOT_JUDGED_SETTLING, "", "", "")
        loe = tuple(math.nan if r and rnd.random() < 0.5 else rnd.random() for r in reasons)
        std = tuple(rnd.random() * 0.1 for _ in range(4))
        step = tuple(math.nan if rnd.random() < 0.02 else rnd.uniform(-0.2, 1.0) for _ in range(4))
        gate = rnd.choice(("airborne", "ground", "disarmed"))
        e = Estimate(5.0 + k * 0.02, loe, std, rnd.random() * 3, gate, (0.0,) * len(STATE_FIELDS),
                     rnd.random() * 40, rnd.random() < 0.2, rnd.choice(("fast", "steady")), step, reasons)
        _, loe_msg, _ = enc.estimate(e)
        got = json.loads(loe_msg)
        for i, r in enumerate(reasons):
            flown[i] = flown[i] or (gate == "airborne" and not r)
        reasons = tuple(r or ("" if flown[i] else NOT_JUDGED_NOT_YET) for i, r in enumerate(reasons))
        sec, nsec = divmod(round(e.t_s * 1e9), 10**9)
        values = {f"loe{i + 1}": v for i, v in enumerate(loe) if not reasons[i]}
        values |= {f"loe{i + 1}_std": v for i, v in enumerate(std) if not reasons[i]}
        values |= {f"loe{i + 1}_step": v for i, v in enumerate(step)}
        values |= {"adapt": e.adapt, "nis": e.nis}
        kept = {key: round(v, 6) for key, v in values.items() if math.isfinite(v)}
        omitted += len(values) - len(kept)
        want = {"timestamp": {"sec": sec, "nsec": nsec}, **kept, "gate": gate,
                "gate_code": {"disarmed": 0, "ground": 1, "airborne": 2}[gate], "degraded": e.degraded,
                "basis": e.basis, **{f"loe{i + 1}_judged": not r for i, r in enumerate(reasons)},
                **{f"loe{i + 1}_not_judged": r for i, r in enumerate(reasons) if r}}
        assert got == want and list(got) == list(want)
    assert counts.values["non_finite_omitted"] == omitted > 0
