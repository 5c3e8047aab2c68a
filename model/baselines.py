"""Baseline forecasters of canonical positions, and the ONNX file the node runs until the MHU one exists.

`constant_velocity` extrapolates the last observed velocity; `zero_velocity` repeats the last pose.
`write_constant_velocity_onnx` builds the former as an ONNX graph with the node's model contract
(input `history` float32 [N, 30, 17, 3] world metres at 25 Hz, output `forecast` [N, H, 17, 3]) and its
metadata, including the per-step, per-joint 95th-percentile error radius measured on Human3.6M subject 11.
Building needs the `onnx` package (train extras); running it needs only onnxruntime.
"""

import json

import numpy as np

from model.data import H36M_VALIDATION_SUBJECT, MODEL_FPS, h36m_positions, load_h36m_subjects, sliding_windows
from model.skeleton import CANONICAL_JOINTS, CANONICAL_PARENTS

HISTORY = 30
HORIZON = 10  # 400 ms at 25 Hz
RADIUS_PERCENTILE = 95
RADIUS_STRIDE = 5  # frames between validation windows: dense enough, far from the 9,000-window full set


def zero_velocity(history, horizon=HORIZON):
    return np.repeat(history[:, -1:], horizon, axis=1)


def constant_velocity(history, horizon=HORIZON):
    velocity = history[:, -1:] - history[:, -2:-1]
    steps = np.arange(1, horizon + 1, dtype=history.dtype).reshape(1, horizon, 1, 1)
    return history[:, -1:] + steps * velocity


def error_radius(predict, h36m_root, subject=H36M_VALIDATION_SUBJECT, horizon=HORIZON):
    """(horizon, 17) metres: the RADIUS_PERCENTILE of the per-joint error over a subject's windows."""
    sequences = load_h36m_subjects(h36m_root, [subject], loader=h36m_positions).values()
    windows = np.concatenate([sliding_windows(s, HISTORY + horizon, RADIUS_STRIDE) for s in sequences])
    predicted = predict(windows[:, :HISTORY])
    errors = np.linalg.norm(predicted - windows[:, HISTORY:], axis=-1)  # (n, horizon, 17)
    return np.percentile(errors, RADIUS_PERCENTILE, axis=0).astype(np.float32), len(windows)


def write_constant_velocity_onnx(path, h36m_root, horizon=HORIZON):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    radius, count = error_radius(constant_velocity, h36m_root, horizon=horizon)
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
    joints = len(CANONICAL_JOINTS)
    graph = helper.make_graph(
        nodes, "constant_velocity",
        [helper.make_tensor_value_info("history", TensorProto.FLOAT, ["N", HISTORY, joints, 3])],
        [helper.make_tensor_value_info("forecast", TensorProto.FLOAT, ["N", horizon, joints, 3])],
        initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="skelcast")
    metadata = {
        "name": "constant_velocity_xyz",
        "representation": "canonical-17 positions, metres, world frame (x forward, y left, z up)",
        "joint_names": json.dumps(list(CANONICAL_JOINTS)),
        "joint_parents": json.dumps(list(CANONICAL_PARENTS)),
        "fps": str(MODEL_FPS),
        "history": str(HISTORY),
        "horizon": str(horizon),
        "units": "m",
        "radius_m": json.dumps(radius.round(5).tolist()),
        "radius_definition": f"{RADIUS_PERCENTILE}th percentile of the per-joint error on {count} windows "
                             f"(stride {RADIUS_STRIDE}) of Human3.6M subject {H36M_VALIDATION_SUBJECT}",
        "trained_on": "nothing: extrapolates the last observed velocity",
    }
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return metadata
