"""node/transport.py on loopback: publisher and subscriber in one process (threads of zmq)."""

import socket
import time

import numpy as np
import pytest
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


def test_publisher_without_subscribers_never_blocks():
    publisher = Publisher("tcp://127.0.0.1:*")
    try:
        start = time.perf_counter()
        for _ in range(10_000):
            publisher.send(b"skelcast/status " + b"x" * 1000)
        assert publisher.sent == 10_000 and time.perf_counter() - start < 5
    finally:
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
