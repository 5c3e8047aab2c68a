"""`skelcast bench`: the node's speed on this machine, the way it runs and the naive way, side by side.

For 1, 4 and 16 tracks (copies of the demo clip, shifted apart) every 25 Hz tick of frames goes through
the node's own path: buffers updated incrementally, one batched model call, one encoded message on a
real ZeroMQ socket. The naive way rebuilds every track's window from its last frames and calls the model
once per track. Reported per tick: the model call alone and frame arrival to publish (p50, p99), and
the sustained tick rate with no pacing (ticks per second the node could keep up with). And how many
onnxruntime kernels one call runs: with few tracks the model's time is their dispatch, not its arithmetic
(the bound), so that count is what a faster graph at one track would have to cut.
"""

import gc
import json
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnxruntime as ort

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.model.data.recording import load_frames
from skelcast.model.data.sensor import Camera, observe_track
from skelcast.model.runtime.contract import HISTORY, SkeletonFrame
from skelcast.model.runtime.rate import FPS, FRAME_NS
from skelcast.node.checks.harness import driverless_node
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.pump import collected_between_ticks
from skelcast.node.runner import Node
from skelcast.node.track_buffer import TrackBuffer
from skelcast.node.transport import Publisher

SOURCE = "bench"  # the benchmarked node's messages' source


def crowd_frames(tracks: int, ticks: int, camera_noise: float | None = None) -> list[list[SkeletonFrame]]:
    """Per tick, the frames of every track (copies of the demo clip in rows of 16 people 1 m apart, the rows 2 m
    apart, so 64 tracks stay well inside the node's workspace), on the 25 Hz grid. With `camera_noise` each
    track is what a stereo camera with that depth noise makes of it (model/data/sensor.py, every effect on, seeded
    per track, one fixed camera watching each: model/data/sensor.py observe_track): noisy, with joints and frames
    missing (NaN)."""
    clip = load_frames(DEMO_CLIP)[: HISTORY + ticks]
    start = -(-time.time_ns() // FRAME_NS) * FRAME_NS
    positions = np.stack([f.positions for f in clip])[None] + np.stack(
        [np.float32([2.0 * (track // 16), track % 16 - 7.5, 0.0]) for track in range(tracks)])[:, None, None]
    if camera_noise is not None:
        positions = np.stack([observe_track(track, np.random.default_rng(k), Camera(depth_noise=camera_noise))
                              for k, track in enumerate(positions)]).astype(np.float32)
    return [[type(frame)(start + k * FRAME_NS, positions[track, k], frame.confidence, track, "bench")
             for track in range(tracks)] for k, frame in enumerate(clip)]


def core_rates() -> tuple[float, float]:
    """(GFLOP/s, GB/s) of one core of this machine: the best of a few float32 1024^3 matrix products, and of
    copies of a 256 MB array (bytes read and written), in a child process whose BLAS has one thread."""
    code = ("import time, numpy as np\n"
            "a = np.ones((1024, 1024), np.float32); b = a.copy()\n"
            "big = np.ones(2 ** 26, np.float32); out = big.copy()\n"
            "def best(f, n):\n    t = []\n    for _ in range(n):\n"
            "        s = time.perf_counter(); f(); t.append(time.perf_counter() - s)\n    return min(t)\n"
            "print(2 * 1024 ** 3 / best(lambda: a @ b, 10) / 1e9,\n"
            "      2 * big.nbytes / best(lambda: np.copyto(out, big), 5) / 1e9)")
    single = {**os.environ, **{k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}}
    flops, bandwidth = subprocess.run([sys.executable, "-c", code], env=single, capture_output=True, text=True,
                                      check=True).stdout.split()
    return float(flops), float(bandwidth)


def bound_ms(cost: dict, part: str, tracks: int, rates: tuple[float, float]) -> float:
    """The least time one tick's forecasts could take on this core: the FLOPs of `tracks` windows of the model's
    `part` at the core's matrix-product rate, or reading its weights once at its copy bandwidth, the larger."""
    flops, bandwidth = rates
    return max(tracks * cost[part]["flops_per_window"] / flops / 1e6, cost[part]["weight_bytes"] / bandwidth / 1e6)


def kernels_per_call(model_path: str | Path, history: Sequence[np.ndarray] | np.ndarray, threads: int = 1) -> int:
    """How many onnxruntime kernels one call of the model on `history` runs (those inside an `If` branch, not the
    `If`), from the profile of the second of two calls. At one window the arithmetic is tiny and each kernel
    costs about the same fixed time to dispatch, so model time / kernels is that cost on this core."""
    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    with tempfile.TemporaryDirectory() as folder:
        options.enable_profiling, options.profile_file_prefix = True, os.path.join(folder, "bench")
        session = ort.InferenceSession(str(model_path), options, providers=["CPUExecutionProvider"])
        feeds = {"history": np.ascontiguousarray(history, dtype=np.float32)}
        for _ in range(2):
            session.run(None, feeds)
        with open(session.end_profiling()) as f:
            events = json.load(f)
    last = max((e for e in events if e.get("name") == "model_run"), key=lambda e: e["ts"])
    return sum(1 for e in events if e.get("cat") == "Node" and e["name"].endswith("_kernel_time")
               and e["args"].get("op_name") != "If" and last["ts"] <= e["ts"] <= last["ts"] + last["dur"])


def bytes_per_track(node: Node, batches: Sequence[Sequence[SkeletonFrame]], tracks: int) -> float:
    """Python memory the node holds per track after `batches` (buffers, calibration, state), by tracemalloc."""
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for batch in batches:
        node.process(batch, batch[0].capture_time_ns)
    held = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    return held / tracks


def _node_way(node, batches, forecaster):
    """The node's path, its garbage collected as Node.run does (once per second of ticks, after a tick's work:
    in the sustained rate, not in a tick's latency); returns (model ms, arrival-to-publish ms) of the ticks that
    forecast."""
    model_ms, total_ms = [], []
    with collected_between_ticks():
        for k, batch in enumerate(batches):
            arrived, before = time.perf_counter(), len(forecaster.calls)
            node.process(batch, batch[0].capture_time_ns)
            if len(forecaster.calls) > before:
                model_ms.append(sum(forecaster.calls[before:]))
                total_ms.append((time.perf_counter() - arrived) * 1e3)
            if k % FPS == FPS - 1:
                gc.collect()
    return model_ms, total_ms


def _naive_way(batches, forecaster, node):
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

    def __getattr__(self, name):  # everything but the timed call is the forecaster's own
        return getattr(self._forecaster, name)

    def __call__(self, history):
        return self.predict(history)["forecast"]

    def predict(self, history):
        start = time.perf_counter()
        out = self._forecaster.predict(history)
        self.calls.append((time.perf_counter() - start) * 1e3)
        return out


def run_bench(model_path: str | Path, track_counts: Sequence[int] = (1, 4, 16), ticks: int = 200, threads: int = 1,
              endpoint: str = "tcp://127.0.0.1:*", camera_noise: float | None = None,
              naive: bool = True) -> tuple[list[dict], tuple[float, float], str | None]:
    """(rows of figures, one per (track count, way), the core's rates); `camera_noise`: see crowd_frames."""
    forecaster = _TimedForecaster(PositionsForecaster(model_path, threads=threads))
    cost = forecaster.cost
    part = None if cost is None else ("model" if "model" in cost else "camera" if camera_noise is not None else "mocap")
    rates = core_rates()
    publisher = Publisher(endpoint)
    rows = []
    try:
        for tracks in track_counts:
            batches = crowd_frames(tracks, ticks, camera_noise)
            for way in ("node", "naive") if naive else ("node",):
                node = driverless_node(forecaster, publisher, SOURCE, max_age_s=1e9)
                started = time.perf_counter()
                if way == "node":
                    model_ms, total_ms = _node_way(node, batches, forecaster)
                else:
                    model_ms, total_ms = _naive_way(batches, forecaster, node)
                elapsed = time.perf_counter() - started
                row = {"tracks": tracks, "way": way, "ticks": len(total_ms),
                       "model_p50_ms": float(np.percentile(model_ms, 50)),
                       "model_p99_ms": float(np.percentile(model_ms, 99)),
                       "publish_p50_ms": float(np.percentile(total_ms, 50)),
                       "publish_p99_ms": float(np.percentile(total_ms, 99)),
                       "ticks_per_s": len(batches) / elapsed}
                if way == "node":
                    if tracks == min(track_counts):  # the same graph at every count: counted once, printed once
                        windows = [t.buffer.window_positions() for t in node.tracks.values() if t.buffer.ready]
                        row["kernels"] = kernels_per_call(model_path, windows[:1], threads)
                    fresh = driverless_node(forecaster, publisher, SOURCE, max_age_s=1e9)
                    row["bytes_per_track"] = bytes_per_track(fresh, batches[:HISTORY + 10], tracks)
                    row["bound_ms"] = None if part is None else bound_ms(cost, part, tracks, rates)
                rows.append(row)
    finally:
        publisher.close()
    return rows, rates, part


def format_rows(rows: Sequence[dict], rates: tuple[float, float], part: str | None, model_path: str | Path,
                threads: int, camera_noise: float | None = None) -> str:
    source = "the demo clip" + ("" if camera_noise is None else f" through a camera, {camera_noise:g} depth noise")
    lines = [f"model {model_path}, onnxruntime threads {threads}, input {source}",
             f"one core: {rates[0]:.0f} GFLOP/s (float32 matrix product), {rates[1]:.1f} GB/s (copy)"
             + ("" if part is None else f"; bound: the {part} part's FLOPs and weights at those rates"),
             (f"{'tracks':>6} {'way':>6} {'model p50':>10} {'p99':>7} {'arrival->publish p50':>21} {'p99':>7} "
             f"{'ticks/s':>8} {'KiB/track':>10} {'bound':>8} {'p50/bound':>10} {'naive/node p99':>15}")]
    by_key = {(r["tracks"], r["way"]): r for r in rows}
    for r in rows:
        ratio = (f"{r['publish_p99_ms'] / by_key[(r['tracks'], 'node')]['publish_p99_ms']:.2f}"
                 if r["way"] == "naive" else "")
        memory = f"{r['bytes_per_track'] / 1024:.0f}" if "bytes_per_track" in r else "-"
        bound = f"{r['bound_ms']:.3f}ms" if r.get("bound_ms") else "-"
        over = f"{r['model_p50_ms'] / r['bound_ms']:.1f}" if r.get("bound_ms") else "-"
        lines.append(f"{r['tracks']:>6} {r['way']:>6} {r['model_p50_ms']:>8.3f}ms {r['model_p99_ms']:>5.3f}ms "
                     f"{r['publish_p50_ms']:>19.3f}ms {r['publish_p99_ms']:>5.3f}ms {r['ticks_per_s']:>8.0f} "
                     f"{memory:>10} {bound:>8} {over:>10} {ratio:>15}")
    fewest = min((r for r in rows if r["way"] == "node"), key=lambda r: r["tracks"])
    lines.append(f"one call runs {fewest['kernels']} onnxruntime kernels: at {fewest['tracks']} track(s) the model "
                 f"p50 is {fewest['model_p50_ms'] * 1e3 / fewest['kernels']:.2f} us per kernel")
    return "\n".join(lines)
