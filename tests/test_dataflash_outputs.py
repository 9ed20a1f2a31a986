"""Motors on the outputs above 14 of a DataFlash log (``mavhealth.ingest.dataflash``): ArduPilot logs
outputs 1-14 in RCOU, 15-18 in RCO2 and 19-32 in RCO3, written one after the other (each with its own
``AP_HAL::micros64()``), RCO2/RCO3 only while one of their outputs is enabled. The logs are synthesised
here (a DataFlash writer below) or rebuilt from a real one of ../shared/data/real with motor 1 moved to
output 17."""

from __future__ import annotations

import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink import DFReader

from mavhealth.errors import InputError
from mavhealth.events import Estimate
from mavhealth.ingest.align import Aligner
from mavhealth.ingest.dataflash import DataflashSource
from mavhealth.ingest.records import Heartbeat, ServoOutput
from mavhealth.pipeline import HealthMonitor
from mavhealth.vehicle import load_profile

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
HOVER = "rrc_ftc/prototype/Hover_good_prop_hover_good_prop_hover_1.BIN"
HEAD = b"\xa3\x95"


# -- a small DataFlash writer -----------------------------------------------------------------------------


class DFWriter:
    """FMT messages, then data messages (``A3 95 <type>`` + the packed fields), as ArduPilot writes."""

    FORMATS = {  # name → (format, columns)
        "PARM": ("QNf", "TimeUS,Name,Value"),
        "EV": ("QB", "TimeUS,Id"),
        "ATT": ("Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw"),
        "RATE": ("Qffffff", "TimeUS,RDes,R,PDes,P,YDes,Y"),
        "RCOU": ("Q" + "H" * 14, "TimeUS," + ",".join(f"C{n}" for n in range(1, 15))),
        "RCO2": ("QHHHH", "TimeUS,C15,C16,C17,C18"),
        "RCO3": ("Q" + "H" * 14, "TimeUS," + ",".join(f"C{n}" for n in range(19, 33))),
    }

    def __init__(self, types):
        self.ids = {"FMT": 0x80}
        self.structs = {"FMT": "<BB4s16s64s"}
        self.out = bytearray(self._fmt(0x80, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"))
        for k, name in enumerate(types):
            self.define(name, 60 + k, *self.FORMATS[name])

    def _fmt(self, type_id: int, name: str, fmt: str, cols: str) -> bytes:
        length = 3 + struct.calcsize("<" + "".join(DFReader.FORMAT_TO_STRUCT[c][0] for c in fmt))
        return HEAD + bytes([0x80]) + struct.pack("<BB4s16s64s", type_id, length, name.encode(), fmt.encode(),
                                                  cols.encode())

    def define(self, name: str, type_id: int, fmt: str, cols: str) -> None:
        self.ids[name] = type_id
        self.structs[name] = "<" + "".join(DFReader.FORMAT_TO_STRUCT[c][0] for c in fmt)
        self.out += self._fmt(type_id, name, fmt, cols)

    def write(self, name: str, *values) -> None:
        values = [v.encode() if isinstance(v, str) else v for v in values]
        self.out += HEAD + bytes([self.ids[name]]) + struct.pack(self.structs[name], *values)

    def save(self, path: Path) -> Path:
        path.write_bytes(bytes(self.out))
        return path


T0_US = 60_000_000
PERIOD_US = 20_000  # 50 Hz
RCOU_AFTER_US = 1_000  # the RCOU of a cycle, after its ATT and RATE


def output_values(i: int, motor_outputs: dict[int, int]) -> list[int]:
    """Outputs 1..32 (index 0..31) of cycle i: motor m at 1400 + 10 m + a ramp, other outputs 900 + n
    (a servo or RC pass-through: something the reader must not take for a motor)."""
    pwm = [900 + n for n in range(1, 33)]
    for m, out in motor_outputs.items():
        pwm[out - 1] = 1400 + 10 * m + i % 50
    return pwm


def write_flight(path: Path, motor_outputs: dict[int, int], groups=("RCO2", "RCO3"), defined=None,
                 cycles: int = 400, skip=lambda name, i: False, late_us: dict | None = None,
                 later: dict | None = None) -> Path:
    """A quad hovering level at 50 Hz, armed from the start: PARM (FRAME_CLASS 1 and SERVO1..32_FUNCTION
    from ``motor_outputs``, motor → 1-based output), EV 10, then per cycle ATT, RATE, RCOU and the
    ``groups`` among RCO2/RCO3 (3 and 6 µs after the RCOU). ``defined``: the types with an FMT (default:
    all, as ArduPilot writes the formats at the start of a log); ``skip(name, i)`` leaves a message out;
    ``late_us[(name, i)]`` delays one; ``later[i]``: parameters written at cycle i."""
    types = list(defined) if defined is not None else list(DFWriter.FORMATS)
    w = DFWriter(types)
    functions = {out: 32 + m for m, out in motor_outputs.items()}
    params = {"FRAME_CLASS": 1.0, "FRAME_TYPE": 1.0, "MOT_PWM_MIN": 1000.0, "MOT_PWM_MAX": 2000.0,
              "MOT_SPIN_ARM": 0.1, "MOT_THST_HOVER": 0.45}
    params |= {f"SERVO{n}_FUNCTION": float(functions.get(n, 0)) for n in range(1, 33)}
    for k, (name, value) in enumerate(params.items()):
        w.write("PARM", T0_US - 1_000_000 + k, name, value)
    w.write("EV", T0_US - 500_000, 10)
    late_us = late_us or {}
    for i in range(cycles):
        t = T0_US + i * PERIOD_US
        for name, value in (later or {}).get(i, {}).items():
            w.write("PARM", t, name, value)
        w.write("ATT", t, 0.0, 0.5, 0.0, -0.5, 90.0, 90.0)
        w.write("RATE", t + 50, 0.0, 1.0, 0.0, -1.0, 0.0, 0.5)
        pwm = output_values(i, motor_outputs)
        t_out = t + RCOU_AFTER_US
        if not skip("RCOU", i):
            w.write("RCOU", t_out + late_us.get(("RCOU", i), 0), *pwm[:14])
        if "RCO2" in groups and not skip("RCO2", i):
            w.write("RCO2", t_out + 3 + late_us.get(("RCO2", i), 0), *pwm[14:18])
        if "RCO3" in groups and not skip("RCO3", i):
            w.write("RCO3", t_out + 6 + late_us.get(("RCO3", i), 0), *pwm[18:32])
    return w.save(path)


def servos(src) -> list[ServoOutput]:
    return [r for r, _ in src if isinstance(r, ServoOutput)]


def rcou_time(i: int) -> int:
    return T0_US + i * PERIOD_US + RCOU_AFTER_US


QUAD = {1: 1, 2: 2, 3: 3, 4: 4}


# -- motors above output 14 ------------------------------------------------------------------------------


def test_a_motor_on_output_17_is_read_from_rco2(tmp_path):
    motors = {1: 17, 2: 2, 3: 3, 4: 4}  # SERVO1_FUNCTION = 0, SERVO17_FUNCTION = 33
    src = DataflashSource(write_flight(tmp_path / "m17.bin", motors, groups=("RCO2",)))
    got = servos(src)
    assert src.facts.motor_channels == (16, 1, 2, 3)
    assert len(got) == 400 and src.stats.bad == 0
    for i, s in enumerate(got):
        pwm = output_values(i, motors)
        assert s.t_boot_us == rcou_time(i) and s.port == 0  # at the RCOU's time, not the RCO2's
        assert len(s.pwm_us) == 32
        assert s.pwm_us[16] == pwm[16] == 1410 + i % 50  # RCO2's C17
        assert s.pwm_us[:18] == tuple(pwm[:18])  # RCOU's C1..C14 (C1: 901, not motor 1), RCO2's C15..C18
        assert s.pwm_us[18:] == (0,) * 14  # outputs 19-32: no RCO3 in this log
    aligner = Aligner([16, 1, 2, 3])  # as the pipeline maps motor 1 to output 17
    np.testing.assert_array_equal(aligner.motor_pwm(got[7]), [1417, 1427, 1437, 1447])


def test_a_motor_on_output_17_arms_the_log_and_reaches_the_monitor(tmp_path):
    """The monitor reads the motor's output: no reason about it in why_no_estimate(). Needs the pipeline
    to take a ServoOutput that already has outputs 1-32 (the reader's, port 0) as it is, not wait for a
    SERVO_OUTPUT_RAW port 1 to pair it with."""
    motors = {1: 17, 2: 2, 3: 3, 4: 4}
    recs = list(DataflashSource(write_flight(tmp_path / "m17.bin", motors, groups=("RCO2",))))
    assert sum(isinstance(r, Heartbeat) and r.armed for r, _ in recs) > 0
    mon = HealthMonitor(load_profile("sitl-quad"))
    for rec, _ in recs:
        mon.feed(rec)
    why = mon.why_no_estimate()
    assert why is None or ("output" not in why and "SERVO" not in why), why
    assert mon.seen["ServoOutput"] == 400


@pytest.mark.parametrize("groups", [("RCO3",), ("RCO2", "RCO3")])
def test_a_motor_on_output_20_is_read_from_rco3(tmp_path, groups):
    motors = {1: 1, 2: 2, 3: 3, 4: 20}
    src = DataflashSource(write_flight(tmp_path / "m20.bin", motors, groups=groups))
    got = servos(src)
    assert src.facts.motor_channels == (0, 1, 2, 19)
    assert len(got) == 400 and src.stats.bad == 0
    for i, s in enumerate(got):
        pwm = output_values(i, motors)
        assert s.t_boot_us == rcou_time(i) and len(s.pwm_us) == 32
        assert s.pwm_us[19] == pwm[19] == 1440 + i % 50  # RCO3's C20
        assert s.pwm_us[:14] == tuple(pwm[:14]) and s.pwm_us[18:] == tuple(pwm[18:])
        assert s.pwm_us[14:18] == (tuple(pwm[14:18]) if "RCO2" in groups else (0,) * 4)
    np.testing.assert_array_equal(Aligner([0, 1, 2, 19]).motor_pwm(got[3]), [1413, 1423, 1433, 1443])


def test_motors_on_outputs_17_and_20_need_both_groups(tmp_path):
    motors = {1: 17, 2: 2, 3: 3, 4: 20}
    src = DataflashSource(write_flight(tmp_path / "m17_20.bin", motors,
                                       skip=lambda name, i: (name, i) in {("RCO2", 5), ("RCO3", 9)}))
    got = servos(src)
    assert [s.t_boot_us for s in got] == [rcou_time(i) for i in range(400) if i not in (5, 9)]
    assert src.stats.bad == 2  # the two RCOU whose RCO2 or RCO3 did not come
    assert all(s.pwm_us[16] == 1410 + i % 50 and s.pwm_us[19] == 1440 + i % 50
               for i, s in zip([i for i in range(400) if i not in (5, 9)], got, strict=True))


@pytest.mark.parametrize("motor, output, missing, defined", [
    (1, 17, "RCO2", ["PARM", "EV", "ATT", "RATE", "RCOU", "RCO3"]),  # no FMT for RCO2 either
    (1, 17, "RCO2", None),  # an FMT, but not one RCO2 message (the outputs 15-18 were disabled)
    (4, 20, "RCO3", None),
])
def test_a_motor_on_an_output_the_log_lacks_is_refused_in_one_line(tmp_path, motor, output, missing,
                                                                  defined):
    motors = dict(QUAD) | {motor: output}
    groups = ("RCO2", "RCO3")
    path = write_flight(tmp_path / "lacks.bin", motors, groups=[g for g in groups if g != missing],
                        defined=defined)
    span = "15-18" if missing == "RCO2" else "19-32"
    with pytest.raises(InputError) as err:
        list(DataflashSource(path))
    msg = str(err.value)
    assert f"motor {motor} on output {output} (SERVO{output}_FUNCTION = {32 + motor}) but the log has no " \
           f"{missing} (outputs {span})" in msg
    assert str(path) in msg and "\n" not in msg


def test_an_rcou_without_its_rco2_is_dropped_and_counted(tmp_path):
    """RCO2 missing, too late (beyond 2 ms) or an RCOU missing: that cycle's frame is not made."""
    motors = {1: 17, 2: 2, 3: 3, 4: 4}
    src = DataflashSource(write_flight(
        tmp_path / "gaps.bin", motors, groups=("RCO2",),
        skip=lambda name, i: (name, i) in {("RCO2", 10), ("RCO2", 11), ("RCOU", 20)},
        late_us={("RCO2", 30): 2_500}))
    got = servos(src)
    kept = [i for i in range(400) if i not in (10, 11, 20, 30)]
    assert [s.t_boot_us for s in got] == [rcou_time(i) for i in kept]
    assert [s.pwm_us[16] for s in got] == [1410 + i % 50 for i in kept]  # never the next cycle's RCO2
    assert src.stats.bad == 3  # 10, 11, 30 (the RCO2 of 20 without its RCOU is ignored)


def test_an_implausible_pwm_on_output_17_is_bad(tmp_path):
    motors = {1: 17, 2: 2, 3: 3, 4: 4}
    path = write_flight(tmp_path / "bad17.bin", motors, groups=("RCO2",))
    data = bytearray(path.read_bytes())
    r = DFReader.DFReader_binary(str(path))
    ofs = r.offsets[r.name_to_id["RCO2"]][50]
    r.close()
    data[ofs + 3 + 8 + 4:ofs + 3 + 8 + 6] = struct.pack("<H", 4000)  # C17 of cycle 50
    path.write_bytes(bytes(data))
    src = DataflashSource(path)
    got = servos(src)
    assert len(got) == 399 and rcou_time(50) not in [s.t_boot_us for s in got] and src.stats.bad == 1


def test_a_motor_moved_to_output_17_during_the_log_is_read_there_or_warned_about(tmp_path, caplog):
    """SERVO17_FUNCTION set to motor 1 mid-log (SERVO1_FUNCTION to 0): with RCO2 in the log the
    outputs are 32 wide from the start; without it they stay RCOU's 16, and the log says so."""
    move = {200: {"SERVO1_FUNCTION": 0.0, "SERVO17_FUNCTION": 33.0}}
    got = servos(DataflashSource(write_flight(tmp_path / "move.bin", QUAD, groups=("RCO2",), later=move)))
    assert len(got) == 400 and all(len(s.pwm_us) == 32 and s.pwm_us[0] == 1410 + i % 50 and
                                   s.pwm_us[16] == 917 for i, s in enumerate(got))
    with caplog.at_level("WARNING", logger="mavhealth.ingest.dataflash"):
        src = DataflashSource(write_flight(tmp_path / "move_no_rco2.bin", QUAD, groups=(), later=move,
                                           defined=["PARM", "EV", "ATT", "RATE", "RCOU"]))
        got = servos(src)
    assert len(got) == 400 and all(len(s.pwm_us) == 16 for s in got)
    assert "output 17 is given a motor's SERVO17_FUNCTION during the log, but the log has no RCO2" \
        in caplog.text


# -- motors on 1..14: as before ----------------------------------------------------------------------------


def test_motors_on_outputs_1_to_14_give_rcou_alone_even_with_rco2_and_rco3_in_the_log(tmp_path):
    """The 16-channel outputs of RCOU alone, whether or not the log has RCO2/RCO3 (servos on 15+)."""
    with_groups = DataflashSource(write_flight(tmp_path / "quad_servos.bin", QUAD))
    without = DataflashSource(write_flight(tmp_path / "quad.bin", QUAD, groups=(),
                                           defined=["PARM", "EV", "ATT", "RATE", "RCOU"]))
    a, b = servos(with_groups), servos(without)
    assert a == b and len(a) == 400
    for i, s in enumerate(a):
        assert s.pwm_us == tuple(output_values(i, QUAD)[:14]) + (0, 0) and s.t_boot_us == rcou_time(i)
    assert with_groups.facts.motor_channels == (0, 1, 2, 3) and with_groups.stats.bad == 0


def test_moving_motor_1_to_output_17_changes_nothing_the_aligner_reads(tmp_path):
    moved = {1: 17, 2: 2, 3: 3, 4: 4}
    a = servos(DataflashSource(write_flight(tmp_path / "quad.bin", QUAD)))
    b = servos(DataflashSource(write_flight(tmp_path / "moved.bin", moved)))
    assert [s.t_boot_us for s in a] == [s.t_boot_us for s in b]
    pa = [Aligner([0, 1, 2, 3]).motor_pwm(s) for s in a]
    pb = [Aligner([16, 1, 2, 3]).motor_pwm(s) for s in b]
    assert all(x is not None and y is not None for x, y in zip(pa, pb, strict=True))
    np.testing.assert_array_equal(np.array(pa), np.array(pb))


# -- a real flight with motor 1 moved to output 17 ---------------------------------------------------------


def real(name: str) -> Path:
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"real log {name} not found under {DATA} (CI puts a copy of shared/ beside the repo)")
    return path


def moved_to_output_17(src: Path, dst: Path) -> Path:
    """A copy of a real log with motor 1 on output 17: SERVO1_FUNCTION 0, a SERVO17_FUNCTION 33 after it,
    an RCO2 (C17 = the RCOU's C1, 4 µs later) after every RCOU, whose C1 becomes 1000."""
    data = src.read_bytes()
    r = DFReader.DFReader_binary(str(src))
    try:
        lengths = {t: r.formats[t].len for t in r.formats}
        msgs = sorted((ofs, t) for t in range(256) if r.counts[t] for ofs in r.offsets[t])
        ids = {name: r.name_to_id[name] for name in ("PARM", "RCOU", "FMT")}
        structs = {t: r.formats[t].msg_struct for t in (ids["PARM"], ids["RCOU"])}
        free = next(t for t in range(1, 255) if t not in r.formats)
    finally:
        r.close()
    rco2 = HEAD + bytes([0x80]) + struct.pack("<BB4s16s64s", free, 3 + 16, b"RCO2", b"QHHHH",
                                              b"TimeUS,C15,C16,C17,C18")
    out = bytearray()
    for k, (ofs, t) in enumerate(msgs):
        body = data[ofs + 3:ofs + lengths[t]]
        if t == ids["PARM"]:
            time_us, name, value = struct.unpack(structs[t], body)
            if name.rstrip(b"\0") == b"SERVO1_FUNCTION":
                out += HEAD + bytes([t]) + struct.pack(structs[t], time_us, name, 0.0)
                out += HEAD + bytes([t]) + struct.pack(structs[t], time_us, b"SERVO17_FUNCTION", 33.0)
                continue
        elif t == ids["RCOU"]:
            v = list(struct.unpack(structs[t], body))
            c1, v[1] = v[1], 1000
            out += HEAD + bytes([t]) + struct.pack(structs[t], *v)
            out += HEAD + bytes([free]) + struct.pack("<QHHHH", v[0] + 4, 0, 0, c1, 0)
            continue
        out += data[ofs:ofs + lengths[t]]
        if k == 0:
            assert t == ids["FMT"]
            out += rco2
    dst.write_bytes(bytes(out))
    return dst


@pytest.fixture(scope="module")
def hover_17(tmp_path_factory):
    path = moved_to_output_17(real(HOVER), tmp_path_factory.mktemp("moved") / "hover_17.bin")
    return list(DataflashSource(real(HOVER))), list(DataflashSource(path))


def test_a_real_flight_with_motor_1_on_output_17_gives_the_same_motor_outputs(hover_17):
    orig, moved = ([r for r, _ in recs if isinstance(r, ServoOutput)] for recs in hover_17)
    assert len(moved) == len(orig) > 900
    assert [s.t_boot_us for s in moved] == [s.t_boot_us for s in orig]
    assert all(m.pwm_us[16] == o.pwm_us[0] and m.pwm_us[1:4] == o.pwm_us[1:4] and m.pwm_us[0] == 1000
               for m, o in zip(moved, orig, strict=True))
    arming = [[(type(r).__name__, getattr(r, "armed", None)) for r, _ in recs if isinstance(r, Heartbeat)]
              for recs in hover_17]
    assert arming[0] == arming[1]  # armed from the same RCOU (the spin-arm PWM is read on output 17)


def test_a_real_flight_with_motor_1_on_output_17_drives_the_monitor_as_the_original(hover_17):
    """The same estimates as from the original log. Needs the pipeline to take a ServoOutput that already
    has outputs 1-32 as it is (see above)."""
    loe = []
    for recs in hover_17:
        mon = HealthMonitor(load_profile("sitl-quad"))
        gates = Counter()
        est = []
        for rec, _ in recs:
            for ev in mon.feed(rec):
                if isinstance(ev, Estimate):
                    gates[ev.gate] += 1
                    est.append((ev.t_s, ev.gate, tuple(ev.loe)))
        assert mon.why_no_estimate() is None, mon.why_no_estimate()
        assert gates["airborne"] > 300
        loe.append(est)
    assert [e[:2] for e in loe[0]] == [e[:2] for e in loe[1]]
    np.testing.assert_array_equal(np.array([e[2] for e in loe[0]]), np.array([e[2] for e in loe[1]]))
