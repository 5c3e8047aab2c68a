"""Training, export to ONNX and graph surgery on exported models (torch, onnx)."""
