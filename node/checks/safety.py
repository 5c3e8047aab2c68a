"""`skelcast safety-check`: what a planner gets from the whole-body set, on clips replayed through the node.

Each clip (a recording, a real depth-camera recording, or a Human3.6M / CMU text file; or, with `--real`, each
folder's recordings of one split played back to back as one session of one sensor, as `skelcast real-check`
plays them) is replayed through Node.step on a stepped clock (node/checks/harness.py), once per miss rate, and
every forecast the node made after `settle_s` of the clip whose recorded future covers its 10 steps is scored
against that future. With `--camera` and `--drop-prob` (as `skelcast dropout-check` has them) the node sees each
clip through the simulated stereo camera and with frames dropped, while the future it is scored against stays
the recording: the set is for where the person is, not for what the camera says. The future at a
25 Hz tick is the recorded frame there or, between two frames at most the node's MAX_GAP_NS apart, their linear
interpolation (as the node's track buffer makes its ticks); a joint the sensor did not see there is not scored:

- whole body inside: every scored joint at every step within its `safety_radius` of the forecast (then
  node/client/geometry.py's bone capsules hold every bone too: a capsule's radius is the larger of its joints');
- the same for the ISO 13855 set: every scored joint of the future inside the observed body's capsules grown at
  1.6 m/s for the horizon, the set the standard falls back on, so that both sets' miss rates are side by side;
- per-joint coverage: the share of joint-steps within `safety_radius`, and within `radius` for comparison;
- volume (m^3): of the union over the 10 steps of the person's capsules and spheres (node/client/geometry.py
  `forecast_volume(person, "safety_radius")`), measured by Monte Carlo in their bounding box on every
  `volume_every`-th forecast, beside the ISO 13855 set for the same horizon: the observed body's capsules
  (`body_volume`) grown by 1.6 m/s x the horizon.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skelcast.model.data.real import load_real
from skelcast.model.data.real_splits import split_tracks
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.checks.dropout import drop_frames, through_camera
from skelcast.node.checks.harness import load_clip, replay_forecasts, session_frames
from skelcast.node.checks.real import recording_clips
from skelcast.node.client.geometry import Capsules, body_volume, forecast_volume, person_array
from skelcast.node.client.separation import ISO13855_SPEED_M_S
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.track_buffer import MAX_GAP_NS

VOLUME_SAMPLES = 20_000  # Monte Carlo points per volume: about 1 % of the bounding box's volume as its error
VOLUME_BATCH = 2_000  # points per distance evaluation: bounds the memory of points x capsules


def union_volume(capsules: Capsules, rng: np.random.Generator, samples: int = VOLUME_SAMPLES) -> float:
    """m^3 of the union of `capsules` (any leading shape), by uniform samples in their bounding box."""
    start, end = (np.asarray(a, np.float64).reshape(-1, 3) for a in (capsules.start, capsules.end))
    radius = np.asarray(capsules.radius, np.float64).reshape(-1)
    low = np.minimum(start, end).min(axis=0) - radius.max()
    high = np.maximum(start, end).max(axis=0) + radius.max()
    inside = 0
    for count in np.diff(np.r_[0:samples:VOLUME_BATCH, samples]):
        inside += int(inside_any(rng.uniform(low, high, (count, 3)), start, end, radius).sum())
    return float(np.prod(high - low) * inside / samples)


def inside_any(points: np.ndarray, start: np.ndarray, end: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(P,) whether each point (P, 3) lies in any of the capsules start-end (C, 3), radius (C,)."""
    axis = end - start
    length2 = np.maximum(np.einsum("ci,ci->c", axis, axis), 1e-12)
    t = np.clip(np.einsum("pci,ci->pc", points[:, None] - start, axis) / length2, 0.0, 1.0)
    gap = points[:, None] - (start + t[..., None] * axis)
    return (np.einsum("pci,pci->pc", gap, gap) <= radius**2).any(axis=1)


def iso13855_capsules(person: dict, horizon_s: float) -> Capsules:
    """The ISO 13855 set of a person for `horizon_s`: the observed body's capsules grown at 1.6 m/s."""
    body = body_volume(person).capsules()
    return Capsules(body.start, body.end, body.radius + ISO13855_SPEED_M_S * horizon_s)


def grid_truth(frames) -> dict[tuple[int, int], np.ndarray]:
    """{(track_id, tick_ns): (17, 3) positions, NaN where unseen} of recorded frames on the 25 Hz grid: the frame at
    a tick, or the linear interpolation of the two around it when they are at most MAX_GAP_NS apart."""
    by_track = {}
    for frame in frames:
        by_track.setdefault(frame.track_id, []).append(frame)
    truth = {}
    for track_id, track in by_track.items():
        times = np.array([f.capture_time_ns for f in track], np.int64)
        positions = np.stack([np.asarray(f.positions, np.float64) for f in track])
        ticks = np.arange(-(-times[0] // FRAME_NS) * FRAME_NS, times[-1] + 1, FRAME_NS)
        after = np.searchsorted(times, ticks)  # the first frame at or after each tick
        for tick, b in zip(ticks.tolist(), after.tolist()):
            if times[b] == tick:
                truth[track_id, tick] = positions[b]
            elif b > 0 and times[b] - times[b - 1] <= MAX_GAP_NS:
                w = (tick - times[b - 1]) / (times[b] - times[b - 1])
                truth[track_id, tick] = (1 - w) * positions[b - 1] + w * positions[b]
    return truth


@dataclass(frozen=True)
class SetCheck:
    """One clip at one miss rate: per scored forecast, whether the whole body stayed inside the set and inside the
    ISO 13855 set; the coverages; the volumes measured."""

    clip: str
    miss_rate: float
    whole_inside: np.ndarray  # (N,) bool
    whole_inside_iso: np.ndarray  # (N,) bool: every scored joint of the future inside the ISO 13855 set
    joint_inside: np.ndarray  # (N, H, 17) bool: within safety_radius (True where not scored)
    joint_inside_radius: np.ndarray  # (N, H, 17) bool: within radius (True where not scored)
    joint_scored: np.ndarray  # (N, H, 17) bool: the sensor saw the joint there
    volume_m3: np.ndarray  # (M,) of the whole-body set, every volume_every-th forecast
    iso_volume_m3: np.ndarray  # (M,) of the ISO 13855 set of the same forecasts


def clip_files(paths: Sequence[str | Path]) -> list[tuple[str, list[SkeletonFrame]]]:
    """[(name, frames)] of replayable files (node/checks/harness.py load_clip)."""
    return [(Path(path).name, load_clip(path)) for path in paths]


def real_sessions(root: str | Path, split: str) -> list[tuple[str, list[SkeletonFrame]]]:
    """[(folder, frames)]: per folder of real recordings, its `split`'s recordings as one session."""
    tracks = split_tracks(load_real(root), split)
    return [(f"{source} ({split} split, {len(clips)} recordings)", session_frames(clips))
            for source, clips in ((s, recording_clips(t)) for s, t in tracks.items() if t)]


def sensed(clips: Sequence[tuple[str, list[SkeletonFrame]]], camera_noise: float | None, drop_prob: float,
           bursts: Sequence[int], seed: int = 0) -> list[tuple[str, list[SkeletonFrame], list[SkeletonFrame]]]:
    """[(name, frames the node sees, recorded frames)]: each clip through the simulated camera (with `camera_noise`)
    and with frames dropped (node/checks/dropout.py, seeded)."""
    rng, out = np.random.default_rng(seed), []
    for name, frames in clips:
        seen = through_camera(frames, camera_noise, rng) if camera_noise is not None else frames
        if drop_prob or bursts:
            seen = drop_frames(seen, drop_prob, bursts, seed)
        out.append((name, seen, frames))
    return out


def check_clip(forecaster: PositionsForecaster, name: str, frames: Sequence[SkeletonFrame], miss_rate: float,
               settle_s: float, volume_every: int, seed: int = 0,
               recorded_frames: Sequence[SkeletonFrame] | None = None) -> SetCheck:
    """The SetCheck of one clip's frames (time order) replayed through a node at `miss_rate`, scored against
    `recorded_frames` (the frames themselves when None)."""
    recorded = grid_truth(frames if recorded_frames is None else recorded_frames)
    settled_ns = frames[0].capture_time_ns + int(settle_s * 1e9)
    rng = np.random.default_rng(seed)
    whole, whole_iso, joints, joints_radius, scored, volumes, iso_volumes = [], [], [], [], [], [], []
    for dt_s, person in replay_forecasts(forecaster, frames, "safety-check", miss_rate=miss_rate):
        forecast = person_array(person, "forecast")
        future = [(person["track_id"], person["origin_ns"] + (k + 1) * FRAME_NS) for k in range(len(forecast))]
        if person["origin_ns"] < settled_ns or not all(key in recorded for key in future):
            continue
        truth = np.stack([recorded[key] for key in future])
        seen = np.isfinite(truth).all(axis=-1)
        error = np.linalg.norm(forecast - np.where(seen[..., None], truth, 0.0), axis=-1)
        inside = (error <= person_array(person, "safety_radius")) | ~seen
        iso = iso13855_capsules(person, len(forecast) * dt_s)
        whole.append(inside.all())
        whole_iso.append(inside_any(truth[seen], iso.start[0], iso.end[0], iso.radius[0]).all())
        joints.append(inside)
        joints_radius.append((error <= person_array(person, "radius")) | ~seen)
        scored.append(seen)
        if len(whole) % volume_every == 1 or volume_every == 1:
            volumes.append(union_volume(forecast_volume(person, "safety_radius").capsules(), rng))
            iso_volumes.append(union_volume(iso, rng))
    shape = (-1, *forecaster.radius.shape)
    return SetCheck(name, miss_rate, np.array(whole, bool), np.array(whole_iso, bool),
                    np.array(joints, bool).reshape(shape), np.array(joints_radius, bool).reshape(shape),
                    np.array(scored, bool).reshape(shape), np.array(volumes), np.array(iso_volumes))


def summary(label: str, checks: Sequence[SetCheck]) -> str:
    """One line: the forecasts of `checks` (one miss rate) together."""
    whole = np.concatenate([c.whole_inside for c in checks])
    if not len(whole):
        return f"{label}: no forecast with its recorded future after the settling time"
    whole_iso, joints, joints_radius, scored, volume, iso = (np.concatenate([getattr(c, f) for c in checks]) for f in (
        "whole_inside_iso", "joint_inside", "joint_inside_radius", "joint_scored", "volume_m3", "iso_volume_m3"))
    missed, missed_iso = int((~whole).sum()), int((~whole_iso).sum())
    return (f"{label}: miss rate {checks[0].miss_rate:g}, {len(whole)} forecasts; whole future inside the set in "
            f"{100 * whole.mean():.2f} % ({missed} missed), inside the ISO 13855 set in {100 * whole_iso.mean():.2f} % "
            f"({missed_iso} missed); joint-steps inside safety_radius {100 * joints[scored].mean():.2f} %, inside "
            f"radius {100 * joints_radius[scored].mean():.2f} %; volume (union over the steps, {len(volume)} "
            f"forecasts) median {np.median(volume):.3f} m^3, 95th percentile {np.percentile(volume, 95):.3f} m^3; "
            f"ISO 13855 set median {np.median(iso):.3f} m^3, 95th {np.percentile(iso, 95):.3f} m^3; median ratio "
            f"{np.median(volume) / np.median(iso):.2f}")


def run_safety_check(forecaster: PositionsForecaster, clips: Sequence[tuple[str, Sequence[SkeletonFrame],
                                                                          Sequence[SkeletonFrame]]],
                     miss_rates: Sequence[float], settle_s: float, volume_every: int) -> str:
    """The report: per miss rate, each (name, frames the node sees, recorded frames) clip and all together."""
    lines = [(f"model {forecaster.name}; forecasts after {settle_s:g} s of each clip; volumes by Monte Carlo "
              f"({VOLUME_SAMPLES} points) on every {volume_every}th forecast")]
    for miss_rate in miss_rates:
        checks = [check_clip(forecaster, name, seen, miss_rate, settle_s, volume_every, recorded_frames=recorded)
                  for name, seen, recorded in clips]
        lines += [summary(f"  {c.clip}", [c]) for c in checks]
        lines.append(summary("  all", checks))
    return "\n".join(lines)
