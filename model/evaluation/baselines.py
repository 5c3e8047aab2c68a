"""The constant-velocity forecaster of canonical positions, and an ONNX file of it with the node's contract.

`constant_velocity` extrapolates the last observed velocity (zero-velocity is `model.evaluate.zero_velocity`).
`write_constant_velocity_onnx` builds the former as an ONNX graph with the node's model contract
(input `history` float32 [N, 30, 17, 3] world metres at 25 Hz, output `forecast` [N, H, 17, 3]) and its
metadata, including the per-step, per-joint 95th-percentile error radius measured on Human3.6M subject 11.
Building needs the `onnx` package (train extras); running it needs only onnxruntime.
"""

import numpy as np

from skelcast.model.evaluation.radius import error_radius, positions_metadata, subject_errors
from skelcast.model.runtime.contract import HISTORY, JOINT_NAMES, POSITIONS_HORIZON


def constant_velocity(history, horizon=POSITIONS_HORIZON):
    velocity = history[:, -1:] - history[:, -2:-1]
    steps = np.arange(1, horizon + 1, dtype=history.dtype).reshape(1, horizon, 1, 1)
    return history[:, -1:] + steps * velocity


def write_constant_velocity_onnx(path, h36m_root, horizon=POSITIONS_HORIZON):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    errors = subject_errors(constant_velocity, h36m_root, horizon)
    radius, count = error_radius(errors), len(errors)
    steps = np.arange(1, horizon + 1, dtype=np.float32).reshape(1, horizon, 1, 1)
    constants = {"last_start": [HISTORY - 1], "prev_start": [HISTORY - 2], "end": [HISTORY], "axis": [1]}
    initializers = [numpy_helper.from_array(np.array(v, dtype=np.int64), k) for k, v in constants.items()]
    initializers.append(numpy_helper.from_array(steps, "steps"))
    nodes = [
        helper.make_node("Slice", ["history", "last_start", "end", "axis"], ["last"]),
        helper.make_node("Slice", ["history", "prev_start", "last_start", "axis"], ["previous"]),
        helper.make_node("Sub", ["last", "previous"], ["velocity"]),
        helper.make_node("Mul", ["steps", "velocity"], ["travel"]),
        helper.make_node("Add", ["last", "travel"], ["forecast"]),
    ]
    joints = len(JOINT_NAMES)
    graph = helper.make_graph(
        nodes, "constant_velocity",
        [helper.make_tensor_value_info("history", TensorProto.FLOAT, ["N", HISTORY, joints, 3])],
        [helper.make_tensor_value_info("forecast", TensorProto.FLOAT, ["N", horizon, joints, 3])],
        initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="skelcast")
    metadata = positions_metadata("constant_velocity_xyz", radius, count,
                                  "nothing: extrapolates the last observed velocity")
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return metadata
