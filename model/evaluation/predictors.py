"""A model to evaluate or export, as a callable history -> forecast: an exported .onnx file or a trainer checkpoint.

Torch is imported only when a checkpoint (.pt) is loaded, so an ONNX file needs the node's dependencies only.
"""

import json
from pathlib import Path

from skelcast.model.runtime.contract import ModelFileError
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster


def load_predictor(path, threads, representation=None):
    """A callable history -> forecast for an exported .onnx file or a trainer checkpoint (.pt).

    Its `labelled` attribute says whether it also takes `action`, an activity one-hot (motion transfer).
    With `representation`, an ONNX file must be of it by its contract (ModelFileError names what is not).
    """
    path = Path(path)
    if path.suffix == ".pt":
        import torch

        from skelcast.model.nets.checkpoint import load_checkpoint

        forecaster, state = load_checkpoint(path)
        torch.set_num_threads(threads)

        def predict(history, action=None):
            labels = {} if action is None else {"action": torch.from_numpy(action)}  # positions models take none
            with torch.no_grad():
                out = forecaster(torch.from_numpy(history), **labels)
            return (out[0] if isinstance(out, tuple) else out).numpy()  # (forecast, present) of a denoising model
        predict.labelled = state["model_config"]["num_labels"] > 0
        return predict
    model = OnnxForecaster(path, threads=threads)
    if representation is not None and (found := model.contract().representation) != representation:
        raise ModelFileError(f"{path}: a {found} model, not a {representation} one")
    model.labelled = "action" in [i.name for i in model.session.get_inputs()]
    return model


def training_seconds(checkpoint, step):
    """Wall seconds the run took to reach `step`, from the metrics log beside the checkpoint (None if absent)."""
    log = Path(checkpoint).with_name("metrics.jsonl")
    if not log.exists():
        return None
    records = [json.loads(line) for line in log.read_text().splitlines()]
    seconds = [r["seconds"] for r in records if "seconds" in r and r["step"] <= step]
    return seconds[-1] if seconds else None


def training_info(path):
    """{"steps", "seconds"} of the run that made a model file or checkpoint."""
    path = Path(path)
    if path.suffix == ".pt":
        import torch

        step = torch.load(path, weights_only=False)["step"]
        return {"steps": step, "seconds": training_seconds(path, step)}
    model = OnnxForecaster(path)
    return {"steps": int(model.metadata.get("training_steps", -1)),
            "seconds": json.loads(model.metadata.get("training_seconds", "null"))}
