"""Running an exported forecaster through onnxruntime (numpy only: what the node and evaluate use)."""

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from skelcast.model.runtime.contract import OUTPUTS, Contract, ModelFileError


class OnnxForecaster:
    """history float32 (N, 30, ...) -> forecast float32 (N, H, ...), one onnxruntime session."""

    def __init__(self, path, threads=1):
        self.path = Path(path)
        if not self.path.is_file():
            raise ModelFileError(f"model file not found: {self.path}")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001 (onnxruntime raises its own untyped errors for a bad file)
            raise ModelFileError(f"{self.path}: not a loadable ONNX model ({exc})") from None
        self.metadata = self.session.get_modelmeta().custom_metadata_map
        inputs = [i.name for i in self.session.get_inputs()]
        outputs = [o.name for o in self.session.get_outputs()]
        if inputs[:1] != ["history"] or outputs[:1] != ["forecast"] or not set(outputs) <= set(OUTPUTS):
            raise ModelFileError(f"{self.path}: expected input 'history' and outputs 'forecast' (and optionally "
                                 f"'present'), found inputs {inputs} and outputs {outputs}")
        self.outputs = outputs

    def contract(self):
        """The file's model contract (model/runtime/contract.py); ModelFileError says what breaks it."""
        return Contract.read(self.metadata, self.path)

    def metadata_json(self, key):
        try:
            return json.loads(self.metadata[key])
        except KeyError:
            raise ModelFileError(f"{self.path}: metadata lacks {key!r}") from None
        except json.JSONDecodeError as exc:
            raise ModelFileError(f"{self.path}: metadata {key!r} is not JSON ({exc})") from None

    def __call__(self, history, **extra_inputs):
        """The forecast of `history` (and any extra inputs, e.g. `action`)."""
        return self.run(history, **extra_inputs)["forecast"]

    def run(self, history, **extra_inputs):
        """{output name: array} of every output the file has ("forecast", and "present" if it estimates it)."""
        feeds = {"history": np.ascontiguousarray(history, dtype=np.float32)}
        feeds.update({k: np.ascontiguousarray(v, dtype=np.float32) for k, v in extra_inputs.items()})
        return dict(zip(self.outputs, self.session.run(self.outputs, feeds)))
