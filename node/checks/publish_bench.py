"""What subscribers that never read cost the node: a benchmark (prints figures),
`python -m skelcast.node.checks.publish_bench`.

The node runs here as `skelcast run` runs it (the demo clip replayed in real time, the shipped model, the
Publisher of node/transport.py) with one planner reading every forecast in a process of its own, alone, then
with idle subscribers beside it that never read: planners' (CONFLATE, node/transport.py's default) or
`skelcast hz`'s (every message queued), all in one other process, or planners in a process each. Each set-up
runs for `--seconds`, in turn, `--rounds` times (the machine's other load then falls on all alike). Reported per
set-up, over every forecast after each run's first 2 s (the track's first window): the node's forecast latency
(capture to published, what status `latency_ms` says), the time Publisher.send took, and the planner's latency
(the forecast's tick to its receipt, what `skelcast hz` says); p50 and p99, and each p99 against the planner
alone. And the CPU time the node's process (all its threads: ZeroMQ's I/O thread too) and the idle subscribers'
processes took per second: what the idle subscribers cost, whatever else the machine does.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time

from skelcast.model.runtime.tomlconfig import PACKAGE_ROOT
from skelcast.node.protocol import topic_prefix
from skelcast.node.transport import Publisher, Subscriber

WARM_UP_S = 2.0  # a track's first forecast waits for its 1.2 s window
FORECAST_TOPIC = topic_prefix("forecast")


def cpu_s() -> float:
    """CPU seconds this process took so far, all its threads, user and system."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def subscribe(endpoint: str, idle: int, conflate: bool) -> None:
    """A subscriber process's part: one planner reading every forecast, or `idle` subscribers that never read.
    Runs until stdin closes, then prints (JSON) the CPU seconds per second it took once connected, and the
    planner's latencies (ms, with each forecast's publish_ns)."""
    latencies, done = [], threading.Event()
    subscribers = [Subscriber(endpoint, "forecast", conflate=conflate) for _ in range(idle or 1)]
    started_cpu_s, started_s = cpu_s(), time.monotonic()
    print("ready", flush=True)
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    if idle:
        done.wait()
    while not done.is_set():
        message = subscribers[0].receive(timeout_s=0.1)
        if message is not None:
            latencies.append(((time.time_ns() - message[1]["origin_ns"]) / 1e6, message[1]["publish_ns"]))
    cpu_per_s = (cpu_s() - started_cpu_s) / (time.monotonic() - started_s)
    print(json.dumps({"cpu_per_s": cpu_per_s, "latencies": latencies}), flush=True)


def start_subscribers(endpoint: str, idle: int = 0, conflate: bool = False) -> subprocess.Popen:
    """A process running subscribe(); it imports this module, which imports nothing heavy at its top."""
    code = f"from skelcast.node.checks.publish_bench import subscribe; subscribe({endpoint!r}, {idle}, {conflate})"
    child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    if child.stdout.readline().strip() != "ready":
        raise RuntimeError("a subscriber process did not start")
    return child


def run_once(forecaster, seconds: float, idle: int, conflate: bool,
             processes: int) -> tuple[tuple[list[float], list[float], list[float]], tuple[float, float]]:
    """(node latencies, send times, planner latencies) in ms, and (the node's, the idle subscribers') CPU seconds
    per second, of one run with `idle` subscribers beside the planner, in `processes` processes."""
    from skelcast.drivers.base import SensorTransform
    from skelcast.drivers.replay import ReplayDriver
    from skelcast.model.data.demo_clip import DEMO_CLIP
    from skelcast.node.runner import Node

    publisher = Publisher("tcp://127.0.0.1:*")
    sends, send = [], publisher.send

    def timed_send(message):
        start = time.perf_counter_ns()
        send(message)
        if message.startswith(FORECAST_TOPIC):
            sends.append((time.perf_counter_ns() - start) / 1e6)

    publisher.send = timed_send
    children = [start_subscribers(publisher.endpoint)]
    children += [start_subscribers(publisher.endpoint, idle // processes, conflate) for _ in range(processes)]
    time.sleep(0.5)  # every connection made before the first forecast
    node = Node(ReplayDriver(DEMO_CLIP, rate=1.0, loop=True), forecaster, publisher, SensorTransform.identity())
    threading.Timer(seconds, node.stop_event.set).start()
    started_ns, node_cpu_s = time.time_ns(), cpu_s()
    node.run()
    node_cpu_s = (cpu_s() - node_cpu_s) / seconds
    for child in children:
        child.stdin.close()
    planner, *idle_processes = [json.loads(child.stdout.read()) for child in children]
    for child in children:
        child.wait()
    publisher.close()
    warm = int(WARM_UP_S * 25)
    planned = [latency for latency, published_ns in planner["latencies"] if published_ns - started_ns > WARM_UP_S * 1e9]
    idle_cpu_s = sum(process["cpu_per_s"] for process in idle_processes)
    return (list(node.latencies_ms)[warm:], sends[warm:], planned), (node_cpu_s, idle_cpu_s)


def main(argv: list[str] | None = None) -> None:
    import numpy as np

    from skelcast.node.forecaster import PositionsForecaster

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--idle", type=int, default=50, help="idle subscribers (default 50)")
    parser.add_argument("--seconds", type=float, default=12.0, help="each run (default 12)")
    parser.add_argument("--rounds", type=int, default=4, help="runs of each set-up, in turn (default 4)")
    args = parser.parse_args(argv)
    forecaster = PositionsForecaster(PACKAGE_ROOT / "model" / "weights" / "mhu_xyz_adaptive_real_lean.onnx")
    setups = {"planner alone": (0, True, 0),
              f"+ {args.idle} idle planners (CONFLATE)": (args.idle, True, 1),
              f"+ {args.idle} idle `hz` subscribers": (args.idle, False, 1),
              f"+ {args.idle} idle planners, a process each": (args.idle, True, args.idle)}
    figures, cpu = {name: ([], [], []) for name in setups}, {name: [] for name in setups}
    for _ in range(args.rounds):
        for name, setup in setups.items():
            measured, cpu_per_s = run_once(forecaster, args.seconds, *setup)
            for pooled, values in zip(figures[name], measured):
                pooled.extend(values)
            cpu[name].append(cpu_per_s)
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; {args.rounds} x {args.seconds:g} s per "
          "set-up; ms, p50 / p99 (p99 against the planner alone); CPU % of one core, mean over the runs")
    print(f"{'':44} {'node latency':>22} {'Publisher.send':>22} {'planner latency':>22} {'node CPU':>9} "
          f"{'idle CPU':>9}")
    alone = [np.percentile(values, 99) for values in figures["planner alone"]]
    for name, measured in figures.items():
        cells = [f"{np.percentile(v, 50):6.2f} / {np.percentile(v, 99):6.2f} ({np.percentile(v, 99) / a:4.2f})"
                 for v, a in zip(measured, alone)]
        node_cpu, idle_cpu = np.mean(cpu[name], axis=0) * 100
        print(f"{name:44} " + " ".join(f"{cell:>22}" for cell in cells) + f" {node_cpu:8.1f}% {idle_cpu:8.1f}%")


if __name__ == "__main__":
    main()
