"""StreamWatch: when the ATTITUDE stream pauses health, and when it does not."""

from mavhealth.stream import StreamWatch


def _feed(watch, times_ms, outputs_too=True):
    notices = []
    for t in times_ms:
        notices += watch.attitude(int(t))
        if outputs_too:
            notices += watch.output(t / 1000)
    return [n.text for n in notices]


def test_a_steady_10_hz_log_with_one_dropout_is_not_a_slow_stream():
    """A single 1.5 s hole in a 10 Hz log (attitude and outputs alike) is a gap the filter restarts
    after, not a slow stream: the median interval stays 0.1 s."""
    times = [k * 100 for k in range(100)] + [11_500 + k * 100 for k in range(100)]
    assert _feed(StreamWatch(4.0, 0.5), times) == []


def test_a_stream_at_the_edge_does_not_flap():
    """A stream that drops to 3.5 Hz and returns to 4.5 Hz: paused once, resumed at most once."""
    times = [k * 20 for k in range(250)]  # 5 s at 50 Hz
    times += [5000 + k * 1000 / 3.5 for k in range(1, 30)]
    t0 = times[-1]
    times += [t0 + k * 1000 / 4.5 for k in range(1, 60)]
    texts = _feed(StreamWatch(4.0, 0.5), times, outputs_too=False)
    assert texts == ["mavhealth: ATTITUDE 3.5 Hz, health paused"], texts  # 4.5 Hz < the 5 Hz to resume
    texts = _feed(w := StreamWatch(4.0, 0.5), times + [times[-1] + k * 100 for k in range(1, 20)], False)
    assert texts[-1] == "mavhealth: ATTITUDE back, health resumed" and len(texts) == 2 and not w.paused


def test_a_reboot_starts_the_window_again():
    w = StreamWatch(4.0, 0.5)
    assert _feed(w, [k * 100 for k in range(100)]) == []
    # after the reboot its time starts at 0 again: no window yet, so 1 s at 1 Hz says nothing yet
    assert _feed(w, [0, 1000], outputs_too=False) == []


def test_a_long_hole_in_both_streams_is_not_called_slow():
    """A 3 s hole in a 10 Hz log: one long interval among short ones."""
    times = [k * 100 for k in range(100)] + [13_000 + k * 100 for k in range(100)]
    assert _feed(StreamWatch(4.0, 0.5), times) == []


def test_a_stream_that_pauses_again_and_again_is_said_once_and_counted():
    """A flooded link: ATTITUDE stopped and came back 13 times in 50 s, each said to the GCS."""
    from mavhealth.stream import SAID

    w, times, t = StreamWatch(4.0, 0.5), [], 0
    for _ in range(12):
        times += [t + k * 20 for k in range(100)]  # 2 s at 50 Hz, then 1.5 s without ATTITUDE
        t = times[-1] + 1500
    texts, ends = [], {times[k] for k in range(99, len(times), 100)}
    for tm in times:
        texts += [n.text for n in w.attitude(int(tm))]
        texts += [n.text for n in w.output(tm / 1000)]
        if tm in ends:  # outputs go on through the hole
            texts += [n.text for n in w.output((tm + 700) / 1000) + w.output((tm + 1400) / 1000)]
    assert w.pauses == 12 and texts.count("mavhealth: no ATTITUDE, health paused") <= 2, texts
    assert len(w.notes) == 2 * SAID and "12 times" in w.summary_notes()[0]


def test_the_rate_check_is_a_setting_and_0_turns_it_off():
    """bench/rates.py measures the estimator below the rate the monitor refuses: min_rate_hz = 0."""
    import pytest

    from mavhealth.config import MonitorConfig
    from mavhealth.errors import ConfigError
    from mavhealth.stream import RateCheck

    with pytest.raises(ConfigError, match="min_rate_hz"):
        MonitorConfig(min_rate_hz=-1.0)
    slow = [k * 500 for k in range(60)]  # 2 Hz
    refuse, keep = RateCheck(4.0, []), RateCheck(0.0, [])
    assert [refuse.take(t) for t in slow][-1] and refuse.too_slow_hz == 2.0
    assert not [keep.take(t) for t in slow][-1] and keep.too_slow_hz is None
    w = StreamWatch(0.0, 0.5)
    assert _feed(w, [k * 20 for k in range(200)] + [4000 + k * 500 for k in range(20)], False) == []
