"""node/input_health.py: flowing, starved (everything that arrives dropped, for a second) or idle."""

import logging

from skelcast.node.input_health import InputHealth
from skelcast.node.messages import InputStatus

S = 1_000_000_000
TICK = 40_000_000


def test_idle_until_used_then_flowing_then_idle_again():
    health = InputHealth()
    assert health.status(0) == InputStatus("idle", "")
    health.used(S)
    assert health.status(S) == health.status(2 * S - 1) == InputStatus("flowing", "")
    assert health.status(2 * S) == InputStatus("idle", "")  # nobody in view


def test_a_second_of_input_all_dropped_is_starved_with_why_until_a_frame_is_used():
    health = InputHealth()
    health.used(0)
    for k in range(1, 40):  # every frame from 40 ms on dropped
        health.dropped("dropped_stale", k * TICK, detail=f"the newest {k} s old")
        if k % 5 == 0:
            health.dropped("driver.errors", k * TICK, 2, "frame of 10 joints, joint_map needs 17")
    assert health.status(S - 1).state == "flowing"  # a frame used less than a second ago
    assert health.status(S + TICK) == InputStatus("starved", "nothing used for 1.0 s, all dropped: 39 dropped_stale "
                                                             "(the newest 39 s old), 14 driver.errors (frame of 10 "
                                                             "joints, joint_map needs 17)")
    assert health.status(39 * TICK + S).state == "idle"  # the drops stopped a second ago: nothing arrives now
    health.used(2 * S)
    assert health.status(2 * S) == InputStatus("flowing", "")


def test_one_drop_is_not_starving():
    health = InputHealth()
    health.dropped("errors", 0)
    assert [health.status(t).state for t in (0, S // 2, S, 2 * S)] == ["idle"] * 4


def test_starving_is_warned_at_once_then_once_a_second_and_its_end_once(caplog):
    health = InputHealth()
    with caplog.at_level(logging.WARNING, logger="skelcast.node.input_health"):
        for k in range(100):  # 4 s of drops
            health.dropped("dropped_out_of_order", k * TICK)
            health.check(k * TICK)
        health.used(100 * TICK)
        health.check(100 * TICK)
        health.check(101 * TICK)
    assert caplog.messages == [f"input starved: nothing used for {s:.1f} s, all dropped: {25 * s + 1} "
                               "dropped_out_of_order" for s in (1, 2, 3)] + ["input no longer starved: flowing"]
