"""node/transport.py and node/client/clients.py on loopback: publisher and subscribers in one process."""

import socket
import threading
import time

import numpy as np
import pytest

from skelcast.node.cli import main
from skelcast.node.client.clients import Rate, echo, measure_rate
from skelcast.node.messages import Forecast, Meta, Person
from skelcast.node.protocol import decode, encode
from skelcast.node.transport import Publisher, Subscriber


def publish_until_received(publisher, subscriber, message, tries=50):
    for _ in range(tries):  # a SUB needs a moment after connect before it gets messages
        publisher.send(message)
        got = subscriber.receive(timeout_s=0.05)
        if got:
            return got
    raise AssertionError("no message arrived")


def test_subscriber_gets_decoded_forecasts():
    publisher = Publisher("tcp://127.0.0.1:*")
    subscriber = Subscriber(publisher.endpoint, "forecast")
    try:
        kind, body = publish_until_received(publisher, subscriber, encode("forecast", {"seq": 1, "x": np.ones(3)}))
        assert kind == "forecast" and body["seq"] == 1 and body["x"].tolist() == [1.0, 1.0, 1.0]
    finally:
        subscriber.close()
        publisher.close()


def test_conflated_subscriber_sees_only_the_newest_and_other_kinds_are_filtered():
    publisher = Publisher("tcp://127.0.0.1:*")
    subscriber = Subscriber(publisher.endpoint, "forecast")
    try:
        publish_until_received(publisher, subscriber, encode("forecast", {"seq": -1}))
        for seq in range(100):  # paced like the node (faster than 25 Hz), read by nobody meanwhile
            publisher.send(encode("forecast", {"seq": seq}))
            publisher.send(encode("status", {"seq": seq}))
            time.sleep(0.002)
        time.sleep(0.2)
        kind, body = subscriber.receive(timeout_s=1)
        assert kind == "forecast" and body["seq"] == 99  # a slow reader skips straight to the newest
        assert subscriber.receive(timeout_s=0.1) is None
    finally:
        subscriber.close()
        publisher.close()


@pytest.mark.slow
def test_a_slow_planner_gets_the_newest_forecast_and_the_status_too():
    """A planner taking 0.3 s a cycle, one conflated socket per kind: each cycle has the newest forecast (no
    backlog) and the status still arrives, though statuses are rarer than forecasts."""
    publisher, stop, sent = Publisher("tcp://127.0.0.1:*"), threading.Event(), {"forecast": -1, "status": -1}
    forecasts, statuses = Subscriber(publisher.endpoint, "forecast"), Subscriber(publisher.endpoint, "status")

    def node():  # forecasts at 25 Hz, a status a second (here 5 a second, for a short test)
        for seq in range(10_000):
            if stop.wait(0.04):
                return
            publisher.send(encode("forecast", {"seq": seq}))
            sent["forecast"] = seq
            if seq % 5 == 0:
                publisher.send(encode("status", {"seq": seq}))
                sent["status"] = seq

    thread = threading.Thread(target=node)
    try:
        thread.start()
        assert forecasts.receive(timeout_s=2) is not None and statuses.receive(timeout_s=2) is not None
        lags, status_seen = [], set()
        for _ in range(8):
            time.sleep(0.3)  # planning
            (_, forecast), (_, status_body) = forecasts.latest(), statuses.latest()
            lags.append(sent["forecast"] - forecast["seq"])
            status_seen.add(status_body["seq"])
    finally:
        stop.set()
        thread.join()
        forecasts.close()
        statuses.close()
        publisher.close()
    assert all(0 <= lag <= 2 for lag in lags), lags  # the newest sent (or one in flight), never 7 behind
    assert len(status_seen) >= 6  # a new status nearly every cycle


def test_latest_without_conflate_drops_the_backlog_and_keeps_the_last_message():
    publisher = Publisher("tcp://127.0.0.1:*")
    subscriber = Subscriber(publisher.endpoint, "forecast", conflate=False)
    try:
        assert subscriber.latest() is None
        publish_until_received(publisher, subscriber, encode("forecast", {"seq": -1}))
        for seq in range(50):  # paced: a burst beyond the publisher's high-water mark would be dropped there
            publisher.send(encode("forecast", {"seq": seq}))
            time.sleep(0.002)
        time.sleep(0.2)
        assert subscriber.latest()[1]["seq"] == 49
        assert subscriber.latest()[1]["seq"] == 49  # nothing new: the same message again, at once
        assert subscriber.receive(timeout_s=0.1) is None  # the backlog is gone
    finally:
        subscriber.close()
        publisher.close()


def status(seq, pad=0):
    return encode("status", {"seq": seq, "pad": b"x" * pad})


def test_publisher_without_subscribers_never_blocks_and_keeps_nothing():
    publisher = Publisher("tcp://127.0.0.1:*")
    try:
        start = time.perf_counter()
        for seq in range(10_000):
            publisher.send(status(seq, pad=1000))
        assert time.perf_counter() - start < 5
        late = Subscriber(publisher.endpoint, "status", conflate=False)
        try:  # nothing was queued for later: the first message a late subscriber gets was sent after it came
            assert publish_until_received(publisher, late, status(-1))[1]["seq"] == -1
        finally:
            late.close()
    finally:
        publisher.close()


def test_a_subscriber_that_does_not_read_loses_messages_and_never_slows_the_publisher():
    publisher = Publisher("tcp://127.0.0.1:*")
    idle = Subscriber(publisher.endpoint, "status", conflate=False)
    try:
        publish_until_received(publisher, idle, status(-1))
        start = time.perf_counter()
        for seq in range(10_000):  # 100 MB: more than the high-water marks and socket buffers hold
            publisher.send(status(seq, pad=10_000))
        assert time.perf_counter() - start < 5
        received = []
        while (message := idle.receive(timeout_s=0.2)) is not None:
            received.append(message[1]["seq"])
        assert 0 < len(received) < 10_000 and received == sorted(received)  # dropped, never reordered
    finally:
        idle.close()
        publisher.close()


def test_udp_copies_carry_the_same_bytes():
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(2)
    publisher = Publisher("tcp://127.0.0.1:*", udp_targets=[("127.0.0.1", receiver.getsockname()[1])])
    try:
        message = encode("meta", {"units": "m"})
        publisher.send(message)
        data, _ = receiver.recvfrom(65536)
        assert data == message and decode(data)[1]["units"] == "m"
    finally:
        publisher.close()
        receiver.close()


def test_bind_failure_names_the_endpoint():
    first = Publisher("tcp://127.0.0.1:*")
    try:
        with pytest.raises(OSError, match=f"cannot bind the publisher to {first.endpoint}"):
            Publisher(first.endpoint)
    finally:
        first.close()


# --- the clients of `skelcast echo` and `skelcast hz` ------------------------------------------------------

def a_forecast(seq):
    person = Person(track_id=3, state="tracked", last_seen_ns=10, observed=np.zeros((17, 3), np.float32),
                    confidence=np.ones(17, np.float32), imputed=np.eye(17, dtype=bool)[4],
                    forecast=np.full((10, 17, 3), 0.5, np.float32), radius=np.full((10, 17), 0.25, np.float32),
                    origin_ns=time.time_ns() - 20_000_000)
    return Forecast(origin_ns=person.origin_ns, seq=seq, publish_ns=time.time_ns(), session="s", source="test",
                    horizon=10, model={"name": "m", "sha256": "0"}, people=[person]).encode()


@pytest.fixture
def publishing():
    """A publisher sending a forecast and a meta message every 10 ms from a thread; yields its endpoint."""
    publisher, stop = Publisher("tcp://127.0.0.1:*"), threading.Event()

    def send():
        seq = 0
        while not stop.wait(0.01):
            publisher.send(a_forecast(seq))
            publisher.send(Meta(horizon=10, model={"name": "m", "sha256": "0"}, miss_rate=0.001).encode())
            seq += 1

    thread = threading.Thread(target=send)
    thread.start()
    yield publisher.endpoint
    stop.set()
    thread.join()
    publisher.close()


def test_echo_describes_each_message(publishing):
    lines = []
    echo(publishing, "forecast", count=2, every=True, write=lines.append)
    assert len(lines) == 2 and int(lines[1].split()[2]) == int(lines[0].split()[2]) + 1  # seq, every message
    assert lines[0].splitlines()[1] == ("  track 3 tracked: pelvis (0.00, 0.00, 0.00) m -> (0.50, 0.50, 0.50) m at "
                                        "+0.40 s, radius up to 0.25 m, imputed 1")
    echo(publishing, "meta", count=1, write=lines.append)
    assert lines[2].startswith('meta: {"joint_names": ["pelvis", ') and '"schema"' not in lines[2]


def test_a_silent_endpoint_is_named_and_exits_2(caplog, free_endpoint):
    endpoint = free_endpoint  # nobody publishes there
    assert main(["echo", "--endpoint", endpoint, "--timeout", "0.2", "--count", "1"]) == 2
    assert main(["hz", "--endpoint", endpoint, "--timeout", "0.2", "--seconds", "1"]) == 2
    assert f"no forecast message from {endpoint} within 0.2 s" in caplog.text
    assert f"no forecast from {endpoint} within 0.2 s" in caplog.text


def test_hz_measures_the_rate_and_latency(publishing):
    rate = measure_rate(publishing, seconds=0.5, timeout_s=2)
    assert len(rate.arrivals) >= 10 and all(0 < ms < 1000 for ms in rate.latencies_ms)
    assert str(Rate((0.0, 0.04, 0.1), (10.0, 20.0, 30.0))) == (
        "rate 20.00 Hz over 3 messages (min gap 40.0 ms, max 60.0 ms); capture-to-receive latency p50 20.0 ms, "
        "p99 29.8 ms")


@pytest.mark.parametrize("command", ["echo", "hz"])
def test_a_malformed_endpoint_is_named_and_exits_2(caplog, command):
    assert main([command, "--endpoint", "garbage", "--timeout", "0.2"]) == 2
    assert ("cannot connect a subscriber to garbage: Invalid argument (addr='garbage') (an endpoint is like "
            "tcp://127.0.0.1:5555)") in caplog.text
