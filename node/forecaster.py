"""The node's model: an ONNX positions forecaster, checked against the node's contract when loaded.

Contract: input `history` float32 [N, 30, 17, 3] (world metres at 25 Hz, canonical joints), output
`forecast` [N, H, 17, 3]; metadata `joint_names` (the canonical 17), `fps` 25, `history` 30, `horizon` H
and `radius_m` [H][17] (metres). A file that breaks any of it is refused at start-up, naming what is wrong.
"""

import hashlib

import numpy as np

from model.runtime import ModelFileError, OnnxForecaster
from model.skeleton import CANONICAL_JOINTS

FPS = 25
HISTORY = 30


class PositionsForecaster:
    def __init__(self, path, threads=1):
        self.model = OnnxForecaster(path, threads=threads)
        meta, where = self.model.metadata, self.model.path
        names = self.model.metadata_json("joint_names")
        if names != list(CANONICAL_JOINTS):
            raise ModelFileError(f"{where}: joint_names {names} are not the canonical 17 {list(CANONICAL_JOINTS)}")
        for key, expected in (("fps", FPS), ("history", HISTORY)):
            if meta.get(key) != str(expected):
                raise ModelFileError(f"{where}: metadata {key} is {meta.get(key)!r}, the node needs {expected}")
        try:
            self.horizon = int(meta["horizon"])
        except (KeyError, ValueError):
            raise ModelFileError(f"{where}: metadata horizon {meta.get('horizon')!r} is not an int") from None
        self.radius = np.asarray(self.model.metadata_json("radius_m"), dtype=np.float32)
        if self.radius.shape != (self.horizon, len(CANONICAL_JOINTS)):
            raise ModelFileError(f"{where}: radius_m is {self.radius.shape}, expected ({self.horizon}, 17)")
        shape = self.model.session.get_inputs()[0].shape
        if list(shape[1:]) != [HISTORY, len(CANONICAL_JOINTS), 3]:
            raise ModelFileError(f"{where}: input history is {shape}, expected [N, 30, 17, 3]")
        self.name = meta.get("name", where.stem)
        self.sha256 = hashlib.sha256(where.read_bytes()).hexdigest()

    def __call__(self, history):
        """(N, 30, 17, 3) -> (N, H, 17, 3) float32."""
        forecast = self.model(history)
        if forecast.shape != (len(history), self.horizon, len(CANONICAL_JOINTS), 3):
            raise ModelFileError(f"{self.model.path}: forecast came out {forecast.shape}")
        return forecast

    def describe(self):
        return {"name": self.name, "sha256": self.sha256}

