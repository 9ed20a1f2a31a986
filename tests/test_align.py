import numpy as np

from mavhealth.ingest.align import Aligner
from mavhealth.ingest.records import Attitude, LocalPosition, ServoOutput


def att(t_ms, roll=0.0):
    return Attitude(t_ms, roll, 0.0, 0.1, 0.01, 0.02, 0.03)


def servo(t_ms, v):
    return ServoOutput(t_ms * 1000, (v, v + 1, v + 2, v + 3, 0, 0, 0, 0))


def test_steps_at_attitude_with_held_pwm_and_fresh_positions():
    a = Aligner([0, 1, 2, 3])
    assert a.push(att(0)) is None  # no PWM yet
    a.push(servo(0, 1500))
    a.push(LocalPosition(0, 1.0, 2.0, -10.0, 1.0, 0.0, 0.0))
    s = a.push(att(20))
    assert s.restart and s.dt_s == 0.0
    np.testing.assert_allclose(s.pwm_us, [1500, 1501, 1502, 1503])
    assert s.mask.all()
    np.testing.assert_allclose(s.y[0:3], [1.02, 2.0, -10.0])  # moved to the attitude time with v
    a.push(servo(40, 1600))  # applies from 40 ms: not to the step ending at 40 ms
    s = a.push(att(40))
    assert not s.restart and s.dt_s == 0.02
    np.testing.assert_allclose(s.pwm_us[0], 1500)
    assert not s.mask[0] and s.mask[3] and np.isnan(s.y[0])  # no new position: left out
    s = a.push(att(60))
    np.testing.assert_allclose(s.pwm_us[0], 1600)


def test_duplicates_and_out_of_order_are_dropped():
    a = Aligner([0, 1, 2, 3])
    a.push(servo(0, 1500))
    a.push(att(20))
    assert a.push(att(20)) is None
    assert a.push(att(10)) is None
    assert a.dropped == 2
    assert a.push(att(40)) is not None


def test_gap_and_reboot_restart_the_stream():
    a = Aligner([0, 1, 2, 3])
    a.push(servo(0, 1500))
    a.push(att(20))
    a.push(servo(880, 1500))
    s = a.push(att(900))  # 0.88 s later: a gap
    assert s.restart and a.gaps == 1
    a.push(servo(10_000, 1500))
    a.push(att(10_020))
    s = a.push(att(50))  # time went back 10 s: a reboot; the old outputs are forgotten
    assert s is None and a.gaps == 3
    a.push(servo(60, 1400))
    s = a.push(att(80))
    assert s.restart and s.pwm_us[0] == 1400


def test_motor_channels_follow_servo_functions():
    a = Aligner([2, 0, 1, 3])
    a.push(servo(0, 1500))
    s = a.push(att(20))
    np.testing.assert_allclose(s.pwm_us, [1502, 1500, 1501, 1503])


def test_outputs_that_stopped_are_not_held_as_if_applied():
    """A SERVO_OUTPUT_RAW whose time is stuck at 0: its first PWM was held for the rest of a flight."""
    a = Aligner([0, 1, 2, 3])
    a.push(servo(0, 1500))
    assert a.push(att(20)) is not None
    for k in range(1, 40):
        a.push(servo(0, 1500 + k))  # the time does not advance: dropped as not newer
        s = a.push(att(20 + 20 * k))
        assert (s is None) == (20 * k > 500 - 20), k
    assert a.stale_pwm > 0


def test_a_frames_motor_pwm_is_one_read_only_array_until_the_channels_change():
    """motor_pwm is asked two or three times per output frame: the same record gives the same array,
    which nothing may change in place; new channels (SERVOn_FUNCTION changed) give new values."""
    import pytest

    al = Aligner([0, 1, 2, 3])
    s = ServoOutput(1_000, (1100, 1200, 1300, 1400, 0, 0, 0, 0))
    a = al.motor_pwm(s)
    assert al.motor_pwm(s) is a and a.tolist() == [1100.0, 1200.0, 1300.0, 1400.0]
    with pytest.raises(ValueError):
        a[0] = 1500.0
    al.set_motor_channels([3, 2, 1, 0])
    assert al.motor_pwm(s).tolist() == [1400.0, 1300.0, 1200.0, 1100.0]
    assert al.motor_pwm(ServoOutput(2_000, (1500,) * 8)).tolist() == [1500.0] * 4
    assert al.motor_pwm(ServoOutput(3_000, (1500, 1500))) is None  # lacks a motor's channel
