"""What the node needs of the model, numpy and onnxruntime only: the model-node contract, the skeleton, rotations, the ONNX forecaster, the per-window radius, wire arrays, config checks."""
