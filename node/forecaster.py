"""The node's model: an ONNX positions forecaster, checked against the model contract when loaded.

The contract (model/runtime/contract.py): input `history` float32 [N, 30, 17, 3] (world metres at 25 Hz,
canonical joints), output `forecast` [N, H, 17, 3], metadata with the joints, rate, window, horizon H and
`radius_m` [H][17]. A file that breaks any of it is refused at start-up, naming what is wrong: the node
makes one forecast when it loads a file, of a person standing still, so outputs of another shape than the
metadata says, or NaN, are found then, not at the first person. A model
that takes missing joints (`takes_missing`) accepts NaN in `history`; one that estimates the present pose
also has the output `present` [N, 17, 3]. A file with `window_radius` metadata gives each window its own
radius (model/runtime/window_radius.py); without it every window gets `radius_m`. A file with `safety_scores` metadata
(`skelcast fit-safety`, model/evaluation/safety.py) carries the body scores the node's whole-body set starts from.
"""

import hashlib
import json

import numpy as np

from skelcast.model.runtime.conformal import read_safety_scores
from skelcast.model.runtime.contract import HISTORY, ModelFileError, input_shape
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.runtime.skeleton import expmap_positions

# The Human3.6M rest pose with its feet on the floor (z = 0): the person of the forecast made at load.
STANDING = expmap_positions(np.zeros((1, 99)))[0]
STANDING[:, 2] -= STANDING[:, 2].min()


class PositionsForecaster:
    def __init__(self, path, threads=1):
        self.model = OnnxForecaster(path, threads=threads)
        where = self.model.path
        contract = self.model.contract()
        if contract.representation != "positions":
            raise ModelFileError(f"{where}: a {contract.representation} model; the node needs a positions model")
        self.horizon, self.radius = contract.horizon, contract.radius_m
        self.window_radius = contract.window_radius  # (N, 30, 17, 3) seen joints -> (N, H, 17) radii, or None
        self.takes_missing = contract.takes_missing  # NaN in `history` for unseen joints and ticks
        try:
            self.safety_scores = read_safety_scores(self.model.metadata)  # (n,) calibration body scores, or empty
        except ValueError as exc:
            raise ModelFileError(f"{where}: {exc}") from None
        self.estimates_present = "present" in self.model.outputs
        # {part: {"flops_per_window", "weight_bytes"}} of a lean file (skelcast lean), for the bench; or None
        self.cost = json.loads(self.model.metadata["cost"]) if "cost" in self.model.metadata else None
        shape = self.model.session.get_inputs()[0].shape
        if list(shape[1:]) != input_shape("positions"):
            expected = ", ".join(map(str, input_shape("positions")))
            raise ModelFileError(f"{where}: input history is {shape}, expected [N, {expected}]")
        self.name = self.model.metadata.get("name", where.stem)
        self.sha256 = hashlib.sha256(where.read_bytes()).hexdigest()
        self._forecast_at_load()

    def _forecast_at_load(self):
        """One forecast of a person standing still for the whole window; ModelFileError if it fails, comes out
        in another shape than the contract's or is not finite."""
        window = np.broadcast_to(STANDING, (1, HISTORY, *STANDING.shape)).astype(np.float32)
        try:
            outputs = self.predict(window)
        except ModelFileError:
            raise
        except Exception as exc:  # noqa: BLE001 (onnxruntime raises its own untyped errors for a graph that cannot run)
            raise ModelFileError(f"{self.model.path}: a forecast at load failed ({exc})") from None
        for name, value in outputs.items():
            if not np.isfinite(value).all():
                raise ModelFileError(f"{self.model.path}: its {name} of a person standing still is not finite "
                                     f"({int(np.isnan(value).sum())} NaN, {int(np.isinf(value).sum())} inf)")

    def __call__(self, history):
        """(N, 30, 17, 3) -> (N, H, 17, 3) float32."""
        return self.predict(history)["forecast"]

    def predict(self, history):
        """(N, 30, 17, 3) -> {"forecast": (N, H, 17, 3)} float32, and "present": (N, 17, 3) when the model
        estimates it."""
        outputs = self.model.run(history)
        joints = input_shape("positions")[1:]
        meaning = f"windows, the metadata's horizon {self.horizon}, joints, xyz"
        shapes = {"forecast": ((len(history), self.horizon, *joints), meaning),
                  "present": ((len(history), *joints), "windows, joints, xyz")}
        for name, (expected, meaning) in shapes.items():
            if name in outputs and outputs[name].shape != expected:
                raise ModelFileError(f"{self.model.path}: output {name} came out {outputs[name].shape}, expected "
                                     f"{expected}: {meaning}")
        return outputs

    def describe(self):
        return {"name": self.name, "sha256": self.sha256}
