"""ZeroMQ transport: the node's PUB socket (plus optional UDP copies) and a planner-side subscriber.

The publisher never blocks: a slow or absent subscriber loses messages (PUB drops at the high-water
mark), it never slows the node. A subscriber reads one kind of message on a socket of its own and by
default keeps only the newest (CONFLATE), which is what a planner wants: the latest forecast, never a
backlog. One kind per socket because CONFLATE keeps one message per socket whatever its topic: a
conflated socket subscribed to forecasts and statuses hands over whichever came last and loses the
forecasts behind a status. A planner opens one Subscriber for forecasts and one for status.
"""

import socket
from collections.abc import Iterable
from typing import Any

import zmq

from skelcast.node.protocol import decode, topic_prefix

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"


def parse_udp_target(text: str) -> tuple[str, int]:
    """(host, port) of a "host:port" UDP target ([publish] udp_targets); ValueError names a bad entry."""
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"udp_targets entry {text!r} is not host:port")
    return host, int(port)


class Publisher:
    """The node's side: binds a ZeroMQ PUB socket at `endpoint` and sends every message there, a copy to each
    of `udp_targets` ((host, port) pairs) as one datagram.

    `endpoint` is where it listens (`tcp://127.0.0.1:*` picks a free port: the attribute `endpoint` then says
    which); `sent` counts the messages sent and `udp_errors` the datagrams the network refused. OSError when it
    cannot bind.
    """

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, udp_targets: Iterable[tuple[str, int]] = (),
                 context: zmq.Context | None = None):
        self._context = context or zmq.Context.instance()
        self._socket = self._context.socket(zmq.PUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.SNDHWM, 16)
        try:
            self._socket.bind(endpoint)
        except zmq.ZMQError as exc:
            self._socket.close()
            raise OSError(f"cannot bind the publisher to {endpoint}: {exc}") from None
        self.endpoint = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self._udp_targets = [(host, int(port)) for host, port in udp_targets]
        self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if self._udp_targets else None
        self.sent = 0
        self.udp_errors = 0

    def send(self, message: bytes) -> None:
        """Publish one message (bytes from node.protocol.encode); never blocks."""
        try:
            self._socket.send(message, zmq.NOBLOCK)
        except zmq.Again:
            pass  # no subscriber room: dropping is the contract
        self.sent += 1
        for target in self._udp_targets:
            try:
                self._udp.sendto(message, target)
            except OSError:
                self.udp_errors += 1

    def close(self) -> None:
        self._socket.close()
        if self._udp:
            self._udp.close()


class Subscriber:
    """What a planner reads the node with: one ZeroMQ SUB socket connected to `endpoint`, for one `kind` of
    message ("forecast", "meta" or "status"; docs/protocol.md), each handed over decoded as (kind, body), the
    body a dict with its arrays as numpy.

    With `conflate` (the default) only the newest message waits: `receive` returns it. Without, every
    message waits in order (`skelcast hz`, `echo --all`), and a reader slower than the node falls
    behind, up to the high-water mark. `latest` never waits and never lags, either way. The node may start
    after the subscriber, stop and restart: ZeroMQ reconnects by itself, and nothing arrives meanwhile.

        forecasts = Subscriber("tcp://127.0.0.1:5555", "forecast")
        message = forecasts.receive(timeout_s=1.0)  # None when no forecast came within the second
        if message is not None:
            kind, body = message
            for person in body["people"]:
                person["forecast"]  # (H, 17, 3) metres, world frame

    OSError when `endpoint` is not one ZeroMQ can connect to; WireError (model/runtime/wire.py) when a message
    does not decode. `close` when done.
    """

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, kind: str = "forecast", conflate: bool = True,
                 context: zmq.Context | None = None):
        self._context = context or zmq.Context.instance()
        self._socket = self._context.socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        if conflate:
            self._socket.setsockopt(zmq.CONFLATE, 1)  # set before connect: keep the newest message only
        self._socket.setsockopt(zmq.SUBSCRIBE, topic_prefix(kind))
        try:
            self._socket.connect(endpoint)
        except zmq.ZMQError as exc:
            self._socket.close()
            raise OSError(f"cannot connect a subscriber to {endpoint}: {exc} (an endpoint is like "
                          f"{DEFAULT_ENDPOINT})") from None
        self._latest = None

    def receive(self, timeout_s: float | None = None) -> tuple[str, dict[str, Any]] | None:
        """(kind, body) of the next message (the newest, with conflate), or None after timeout_s (None = wait for
        ever)."""
        if timeout_s is not None and not self._socket.poll(int(timeout_s * 1000)):
            return None
        self._latest = decode(self._socket.recv())
        return self._latest

    def latest(self) -> tuple[str, dict[str, Any]] | None:
        """(kind, body) of the newest message received, without waiting: whatever is waiting is read and all but
        the newest dropped; when nothing new came, the same message as last time (None before the first). For
        a planner's loop at its own rate: the newest forecast, never a backlog (its `publish_ns` says how old)."""
        newest = None
        while True:
            try:
                newest = self._socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
        if newest is not None:
            self._latest = decode(newest)
        return self._latest

    def close(self) -> None:
        self._socket.close()
