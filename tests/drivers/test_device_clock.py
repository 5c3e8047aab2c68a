"""drivers/device_clock.py: a device's clock mapped to the host's through restarts, jumps, wraps and wild stamps."""

import logging

import pytest

from skelcast.drivers.device_clock import DeviceClock

HOST0 = 1_700_000_000_000_000_000  # epoch ns
PERIOD_US = 40_000  # a 25 Hz device
DELAY_NS = 2_000_000  # how long each message waits before the host reads it


def sent(k):
    """Host time (ns) the device sent its message k."""
    return HOST0 + k * PERIOD_US * 1000


def stamp(clock, k, device_us, delay_ns=DELAY_NS):
    """What the clock releases for message k (stamped `device_us`, a u32), as [(k, host ns)]."""
    return clock.stamp(k, device_us & 0xFFFFFFFF, sent(k) + delay_ns)


def test_the_offset_is_the_least_delay_but_never_one_stamp_alone():
    clock = DeviceClock("test")
    assert stamp(clock, 0, 0, delay_ns=9_000_000) == [(0, sent(0) + 9_000_000)]  # all it knows
    # One message 7 ms less delayed: no more than one stamp, so the first still holds ...
    assert stamp(clock, 1, PERIOD_US) == [(1, sent(1) + 9_000_000)]
    # ... until a second says the same; from there each capture time is the send time + the least delay.
    assert stamp(clock, 2, 2 * PERIOD_US) == [(2, sent(2) + DELAY_NS)]
    for k in range(3, 50):
        assert stamp(clock, k, k * PERIOD_US, delay_ns=DELAY_NS + (k % 7) * 1_000_000) == [(k, sent(k) + DELAY_NS)]
    assert clock.resets == clock.outliers == 0


@pytest.mark.parametrize("wild_s", [100.0, -100.0, 0.6, -0.6, 2000.0])
def test_one_wild_stamp_is_dropped_counted_and_never_moves_the_offset(wild_s, caplog):
    clock = DeviceClock("bridge")
    for k in range(30):
        stamp(clock, k, k * PERIOD_US)
    offset = clock.offset_ns
    with caplog.at_level(logging.WARNING, logger="skelcast.drivers.device_clock"):
        assert stamp(clock, 30, 30 * PERIOD_US + int(wild_s * 1e6)) == []  # held: it might start a jump
        assert stamp(clock, 31, 31 * PERIOD_US) == [(31, sent(31) + DELAY_NS)]  # it did not
    assert (clock.offset_ns, clock.outliers, clock.resets) == (offset, 1, 0)
    assert caplog.messages == [(f"bridge: dropped 1 wild stamp(s), device time {wild_s:+.3f} s off the clock's "
                                "estimate (1 so far)")]


def test_wild_stamps_are_warned_of_at_most_once_a_second(caplog):
    clock = DeviceClock("test")
    with caplog.at_level(logging.WARNING, logger="skelcast.drivers.device_clock"):
        for k in range(100):  # every other stamp wild, for 4 s
            stamp(clock, k, k * PERIOD_US + (100_000_000 if k % 2 else 0))
    assert clock.outliers == 49 and len(caplog.messages) == 4
    assert caplog.messages[-1].endswith("(40 so far)")  # at 0.08, 1.08, 2.08 and 3.08 s


def test_a_stamp_too_early_within_the_tolerance_does_not_set_the_offset():
    clock = DeviceClock("test")
    for k in range(30):
        stamp(clock, k, k * PERIOD_US)
    stamp(clock, 30, 30 * PERIOD_US + 400_000)  # 0.4 s ahead: believable, so used, but alone
    assert stamp(clock, 31, 31 * PERIOD_US) == [(31, sent(31) + DELAY_NS)]


@pytest.mark.parametrize("jump_s", [100.0, -100.0, 0.7, -2000.0])
def test_a_jump_is_confirmed_by_three_stamps_which_it_delivers_restamped(jump_s, caplog):
    clock = DeviceClock("bridge")
    for k in range(30):
        stamp(clock, k, k * PERIOD_US)
    jump_us = int(jump_s * 1e6)
    with caplog.at_level(logging.WARNING, logger="skelcast.drivers.device_clock"):
        assert stamp(clock, 30, 30 * PERIOD_US + jump_us) == []
        assert stamp(clock, 31, 31 * PERIOD_US + jump_us) == []
        # The third confirms: all three come out, on the host clock (the device's new time mapped back to it).
        assert stamp(clock, 32, 32 * PERIOD_US + jump_us) == [(k, sent(k) + DELAY_NS) for k in (30, 31, 32)]
    assert stamp(clock, 33, 33 * PERIOD_US + jump_us) == [(33, sent(33) + DELAY_NS)]
    assert (clock.resets, clock.outliers) == (1, 0)
    assert caplog.messages == [(f"bridge: clock re-synchronised (its time jumped {jump_s:+.3f} s against the host's, "
                                f"3 stamps in a row): offset moved {-jump_s:+.3f} s")]


def test_wild_stamps_that_disagree_with_each_other_are_no_jump():
    clock = DeviceClock("test")
    for k in range(30):
        stamp(clock, k, k * PERIOD_US)
    for k, wild_s in zip(range(30, 36), (100, -50, 7, 300, -2, 60)):
        assert stamp(clock, k, k * PERIOD_US + wild_s * 1_000_000) == []
    assert clock.resets == 0 and clock.outliers == 5  # one still held
    assert stamp(clock, 36, 36 * PERIOD_US) == [(36, sent(36) + DELAY_NS)] and clock.outliers == 6


def test_a_restart_the_device_reports_resynchronises_at_the_next_stamp(caplog):
    clock = DeviceClock("bridge")
    clock.reset("a hello")  # before the first stamp: nothing to re-synchronise
    for k in range(30):
        stamp(clock, k, 5_000_000 + k * PERIOD_US)  # up 5 s
    with caplog.at_level(logging.WARNING, logger="skelcast.drivers.device_clock"):
        clock.reset("a hello: the bridge restarted")
        assert stamp(clock, 30, 0) == [(30, sent(30) + DELAY_NS)]  # its time from 0, at once
    assert stamp(clock, 31, PERIOD_US) == [(31, sent(31) + DELAY_NS)]
    assert (clock.resets, clock.outliers) == (1, 0)
    assert caplog.messages == ["bridge: clock re-synchronised (a hello: the bridge restarted): offset moved +6.200 s"]


def test_device_time_unwraps_to_the_nearest_and_a_wild_stamp_counts_no_wrap():
    clock = DeviceClock("test")
    start_us = (1 << 32) - 10 * PERIOD_US  # wraps at message 10
    for k in range(20):
        if k == 12:  # half the u32 range away: it must not count as a wrap
            assert stamp(clock, k, (start_us + k * PERIOD_US + (1 << 31)) & 0xFFFFFFFF) == []
            continue
        assert stamp(clock, k, (start_us + k * PERIOD_US) & 0xFFFFFFFF) == [(k, sent(k) + DELAY_NS)]
    assert (clock.resets, clock.outliers) == (0, 1)


def test_a_clock_that_drifts_is_followed():
    """100 ppm slow (a cheap crystal): 0.12 s behind after 20 minutes, which an offset set once would keep."""
    clock = DeviceClock("test", wrap_bits=None)
    for k in range(30_000):  # 20 minutes at 25 Hz
        device_us = int(k * PERIOD_US * (1 - 1e-4))
        (released,) = clock.stamp(k, device_us, sent(k) + DELAY_NS)
        assert abs(released[1] - sent(k) - DELAY_NS) < 1_000_000  # within 1 ms of the truth
    assert clock.resets == clock.outliers == 0
