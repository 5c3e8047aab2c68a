"""`skelcast bench`: the node's speed on this machine, the way it runs and the naive way, side by side.

For 1, 4 and 16 tracks (copies of the demo clip, shifted apart) every 25 Hz tick of frames goes through
the node's own path: buffers updated incrementally, one batched model call, one encoded message on a
real ZeroMQ socket. The naive way rebuilds every track's window from its last frames and calls the model
once per track. Reported per tick: the model call alone and frame arrival to publish (p50, p99), and
the sustained tick rate with no pacing (ticks per second the node could keep up with).
"""

import time

import numpy as np

from skelcast.drivers.base import SensorTransform
from skelcast.model.contract import FRAME_NS, HISTORY
from skelcast.model.demo_clip import DEMO_CLIP
from skelcast.model.recording import load_frames
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.runner import Node
from skelcast.node.track_buffer import TrackBuffer
from skelcast.node.transport import Publisher


class _NoDriver:
    name = "bench"

    def stop(self):
        pass


def crowd_frames(tracks, ticks):
    """Per tick, the frames of every track (copies of the demo clip in rows of 16 people 1 m apart, the rows 2 m
    apart, so 64 tracks stay well inside the node's workspace), on the 25 Hz grid."""
    clip = load_frames(DEMO_CLIP)[: HISTORY + ticks]
    start = -(-time.time_ns() // FRAME_NS) * FRAME_NS
    out = []
    for k, frame in enumerate(clip):
        batch = []
        for track in range(tracks):
            positions = frame.positions + np.float32([2.0 * (track // 16), track % 16 - 7.5, 0.0])
            batch.append(type(frame)(start + k * FRAME_NS, positions, frame.confidence, track, "bench"))
        out.append(batch)
    return out


def _node_way(node, batches, forecaster):
    """The node's path; returns (model ms, arrival-to-publish ms) of the ticks that forecast."""
    model_ms, total_ms = [], []
    for batch in batches:
        arrived, before = time.perf_counter(), len(forecaster.calls)
        node.process(batch, batch[0].capture_time_ns)
        if len(forecaster.calls) > before:
            model_ms.append(sum(forecaster.calls[before:]))
            total_ms.append((time.perf_counter() - arrived) * 1e3)
    return model_ms, total_ms


def _naive_way(batches, forecaster, publisher, node):
    """Rebuild each window from its last frames and call the model per track, every tick."""
    model_ms, total_ms, recent = [], [], {}
    for batch in batches:
        arrived = time.perf_counter()
        entries = []
        for frame in batch:
            frames = recent.setdefault(frame.track_id, [])
            frames.append(frame)
            del frames[:-HISTORY]
            if len(frames) == HISTORY:
                buffer = TrackBuffer(frame.track_id)
                for old in frames:
                    buffer.add(old)
                entries.append((frame, buffer))
        if entries:
            before = len(forecaster.calls)
            people = [{"track_id": f.track_id, "forecast": forecaster(b.window_positions()[None])[0]}
                      for f, b in entries]
            node._publish_forecast(batch[0].capture_time_ns, people)
            model_ms.append(sum(forecaster.calls[before:]))
            total_ms.append((time.perf_counter() - arrived) * 1e3)
    return model_ms, total_ms


class _TimedForecaster:
    """The forecaster with the duration (ms) of each model call recorded."""

    def __init__(self, forecaster):
        self._forecaster, self.calls = forecaster, []
        self.horizon, self.radius, self.describe = forecaster.horizon, forecaster.radius, forecaster.describe
        self.takes_missing, self.window_radius = forecaster.takes_missing, forecaster.window_radius

    def __call__(self, history):
        return self.predict(history)["forecast"]

    def predict(self, history):
        start = time.perf_counter()
        out = self._forecaster.predict(history)
        self.calls.append((time.perf_counter() - start) * 1e3)
        return out


def run_bench(model_path, track_counts=(1, 4, 16), ticks=200, threads=1, endpoint="tcp://127.0.0.1:*"):
    """Rows of figures, one per (track count, way)."""
    forecaster = _TimedForecaster(PositionsForecaster(model_path, threads=threads))
    publisher = Publisher(endpoint)
    rows = []
    try:
        for tracks in track_counts:
            batches = crowd_frames(tracks, ticks)
            for way in ("node", "naive"):
                node = Node(_NoDriver(), forecaster, publisher, SensorTransform.identity(), max_age_s=1e9)
                started = time.perf_counter()
                if way == "node":
                    model_ms, total_ms = _node_way(node, batches, forecaster)
                else:
                    model_ms, total_ms = _naive_way(batches, forecaster, publisher, node)
                elapsed = time.perf_counter() - started
                rows.append({"tracks": tracks, "way": way, "ticks": len(total_ms),
                             "model_p50_ms": float(np.percentile(model_ms, 50)),
                             "model_p99_ms": float(np.percentile(model_ms, 99)),
                             "publish_p50_ms": float(np.percentile(total_ms, 50)),
                             "publish_p99_ms": float(np.percentile(total_ms, 99)),
                             "ticks_per_s": len(batches) / elapsed})
    finally:
        publisher.close()
    return rows


def format_rows(rows, model_path, threads):
    lines = [f"model {model_path}, onnxruntime threads {threads}",
             f"{'tracks':>6} {'way':>6} {'model p50':>10} {'p99':>7} {'arrival->publish p50':>21} {'p99':>7} "
             f"{'ticks/s':>8} {'naive/node p99':>15}"]
    by_key = {(r["tracks"], r["way"]): r for r in rows}
    for r in rows:
        ratio = (f"{r['publish_p99_ms'] / by_key[(r['tracks'], 'node')]['publish_p99_ms']:.2f}"
                 if r["way"] == "naive" else "")
        lines.append(f"{r['tracks']:>6} {r['way']:>6} {r['model_p50_ms']:>8.3f}ms {r['model_p99_ms']:>5.3f}ms "
                     f"{r['publish_p50_ms']:>19.3f}ms {r['publish_p99_ms']:>5.3f}ms {r['ticks_per_s']:>8.0f} {ratio:>15}")
    return "\n".join(lines)
