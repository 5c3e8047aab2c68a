"""What the node learned of its sensor, kept across restarts in one JSON file: the radius calibration, the
expert weights and the whole-body scores, with the sha256 of the model they were learned for.

A file that does not fit (unreadable, another model, another horizon) is reported and the node starts fresh:
wide radii and the model trusted, which is safe. Saving writes a temporary file and renames it, so a crash
mid-write leaves the previous state whole.
"""

import json
import logging
import os
from pathlib import Path

from skelcast.node.calibration import BodyCalibration, RadiusCalibration
from skelcast.node.experts import ExpertMixture

log = logging.getLogger(__name__)

STATE_FORMAT = "skelcast/sensor_state/1"
STATE_EVERY_NS = 10_000_000_000  # how often the sensor state is saved while the node runs (and at stop)


def load_sensor_state(path: Path, model_sha256: str, calibration: RadiusCalibration, experts: ExpertMixture,
                      body: BodyCalibration) -> bool:
    """Load the state saved at `path` into `calibration`, `experts` and `body`; whether it was loaded. False (logged)
    when there is none or it does not fit: then the three may hold part of it, and the caller starts them fresh."""
    try:
        state = json.loads(path.read_text())
    except FileNotFoundError:
        log.info("no saved sensor state at %s yet: starting uncalibrated", path)
        return False
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        log.warning("cannot read the sensor state %s (%s): starting uncalibrated", path, exc)
        return False
    try:
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise ValueError(f"not a {STATE_FORMAT} file")
        if state.get("model_sha256") != model_sha256:
            raise ValueError(f"saved for another model (sha256 {str(state.get('model_sha256'))[:12]}, this one "
                             f"{model_sha256[:12]})")
        calibration.load(state["radius_calibration"])
        experts.load(state["experts"])
        body.load(state.get("body_scores", []))  # a state saved before the whole-body set has none
    except (ValueError, KeyError, TypeError) as exc:
        log.warning("the sensor state %s does not fit (%s): starting uncalibrated", path, exc)
        return False
    log.info("started from the sensor state saved at %s", path)
    return True


def save_sensor_state(path: Path, model_sha256: str, calibration: RadiusCalibration, experts: ExpertMixture,
                      body: BodyCalibration) -> bool:
    """Write the state to `path` atomically; whether it was written (a failure is logged)."""
    state = {"format": STATE_FORMAT, "model_sha256": model_sha256, "radius_calibration": calibration.state(),
             "experts": experts.state(), "body_scores": body.state()}
    temporary = path.with_name(path.name + ".tmp")
    try:
        temporary.write_text(json.dumps(state))
        os.replace(temporary, path)
    except OSError as exc:
        log.error("cannot save the sensor state to %s: %s", path, exc)
        return False
    return True
