"""Planner-side clients of the forecast stream: `skelcast echo` (messages, readably) and `skelcast hz` (rate).

Both read through node/transport.py's Subscriber. A node that sends nothing within the timeout is a
TimeoutError naming the endpoint.
"""

import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from skelcast.node.transport import Subscriber


def subscribe(endpoint: str, kind: str, every: bool = False) -> Subscriber:
    """A Subscriber for one kind: forecasts newest-only (CONFLATE) unless `every`, other kinds every message."""
    return Subscriber(endpoint, kind, conflate=kind == "forecast" and not every)


def echo(endpoint: str, kind: str = "forecast", count: int = 0, timeout_s: float = 5.0, every: bool = False,
         write: Callable[[str], Any] = print) -> None:
    """Write `count` messages (0 = for ever) of one kind, each described by describe_message."""
    subscriber = subscribe(endpoint, kind, every)
    try:
        for _ in range(count) if count else iter(int, 1):
            message = subscriber.receive(timeout_s=timeout_s)
            if message is None:
                raise TimeoutError(f"no {kind} message from {endpoint} within {timeout_s} s")
            write(describe_message(*message))
    finally:
        subscriber.close()


def describe_message(kind: str, body: Mapping[str, Any]) -> str:
    """A decoded message as text: a forecast's people one line each, other kinds as JSON, a status after a line
    of what a person watching it looks for first."""
    text = json.dumps({k: v for k, v in body.items() if k not in ("schema", "version", "kind")}, default=str)
    if kind == "status":
        feed, driver = body["input"], body["driver"]
        return (f"status: input {feed['state']}" + (f" ({feed['reason']})" if feed["reason"] else "")
                + f", driver {driver['state']}"
                + (f" ({driver['last_error']})" if driver["state"] != "running" and driver["last_error"] else "")
                + f", in {body['input_hz']:.1f} Hz, out {body['output_hz']:.1f} Hz, tracks {body['tracks']}\n  {text}")
    if kind != "forecast":
        return f"{kind}: {text}"
    lines = [(f"forecast seq {body['seq']} origin {body['origin_ns']} ns, {len(body['people'])} people, "
             f"horizon {body['horizon']} x {body['dt_s'] * 1000:.0f} ms, model {body['model']['name']}")]
    for person in body["people"]:
        pelvis_now, pelvis_end = person["observed"][0], person["forecast"][-1, 0]
        lines.append(f"  track {person['track_id']} {person['state']}: pelvis "
                     f"({pelvis_now[0]:.2f}, {pelvis_now[1]:.2f}, {pelvis_now[2]:.2f}) m -> "
                     f"({pelvis_end[0]:.2f}, {pelvis_end[1]:.2f}, {pelvis_end[2]:.2f}) m at "
                     f"+{body['horizon'] * body['dt_s']:.2f} s, radius up to {person['radius'][-1].max():.2f} m, "
                     f"imputed {int(person['imputed'].sum())}")
    return "\n".join(lines)


@dataclass(frozen=True)
class Rate:
    """The forecasts one `measure_rate` received: their arrival times (monotonic seconds) and capture-to-receive
    latencies (ms, from each message's origin_ns to the receiving host's clock, so between two machines they
    include the offset of their clocks). `str` is the summary line `skelcast hz` prints.
    """

    arrivals: tuple[float, ...]
    latencies_ms: tuple[float, ...]

    def __str__(self) -> str:
        gaps = np.diff(self.arrivals)
        return (f"rate {1 / gaps.mean():.2f} Hz over {len(self.arrivals)} messages (min gap {gaps.min() * 1000:.1f} "
                f"ms, max {gaps.max() * 1000:.1f} ms); capture-to-receive latency p50 "
                f"{np.percentile(self.latencies_ms, 50):.1f} ms, p99 {np.percentile(self.latencies_ms, 99):.1f} ms")


def measure_rate(endpoint: str, seconds: float = 5.0, timeout_s: float = 5.0) -> Rate:
    """Every forecast for `seconds`, like `ros2 topic hz`: a Rate (print it for the summary line)."""
    subscriber = subscribe(endpoint, "forecast", every=True)
    try:
        arrivals, latencies, deadline = [], [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            message = subscriber.receive(timeout_s=timeout_s)
            if message is None:
                raise TimeoutError(f"no forecast from {endpoint} within {timeout_s} s")
            arrivals.append(time.monotonic())
            latencies.append((time.time_ns() - message[1]["origin_ns"]) / 1e6)
    finally:
        subscriber.close()
    return Rate(tuple(arrivals), tuple(latencies))
