"""A trainer checkpoint's model: the `ModelConfig` it carries and the one `build_model` that builds it (torch).

`Trainer.save` (model/training/train.py) writes checkpoint.pt with "model_config" (a ModelConfig as a dict) beside
the weights ("forecaster"), as nanoGPT saves its GPTConfig: export and evaluation rebuild the forecaster
from that entry and the weights alone, without the trainer, its config schema or the training data.
Checkpoints written before they carried a ModelConfig are not supported: `load_state` refuses them.
"""

import json
from dataclasses import dataclass

import torch

from skelcast.model.nets.expmap import ExpmapForecaster
from skelcast.model.nets.mhu import MotionPredictor
from skelcast.model.nets.positions import POSE_DIM, PositionsPredictor, WorldPositionsModel
from skelcast.model.nets.rnn_baselines import BASELINES
from skelcast.model.runtime.contract import ModelFileError
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster


@dataclass(frozen=True)
class ModelConfig:
    """What a forecaster is, its weights and normalisation buffers aside."""

    representation: str  # "positions" (the node's model) or "expmap" (the paper's)
    embed_dim: int
    hidden_dim: int
    attention_dim: int
    architecture: str = "mhu"  # exp-map: or a baseline of model/nets/rnn_baselines.py, which reads hidden_dim only
    context: str = "attention"  # exp-map MHU: or "encoder" (MHU-MSE, MHU-Gram)
    features: str | None = None  # exp-map MHU: its skeleton x (mhu.FEATURES); the positions x is fixed
    num_labels: int = 0  # exp-map MHU: the activities it is conditioned on (Sec. 4.3)
    columns: tuple[int, ...] | None = None  # exp-map: the modelled columns of the 99, in the model's order
    masked: bool = False  # positions: takes NaN for unseen joints and frames (model/nets/positions.py)
    denoise: bool = False  # positions: estimates the present pose, a second output
    present_correction: bool = False  # positions, denoise: an MLP corrects the filtered present pose


def build_model(config, stats=None):
    """The forecaster `config` describes, with freshly initialised weights.

    `stats` are the values of its normalisation buffers, measured on the training data: (lo, hi) per
    modelled column for exp-map, (feature_mean, feature_std) for positions. Without them the buffers are
    placeholders of the right shape, for a checkpoint's state_dict to fill.
    """
    if config.representation == "positions":
        mean, std = stats if stats is not None else (torch.zeros(2 * POSE_DIM), torch.ones(2 * POSE_DIM))
        return WorldPositionsModel(PositionsPredictor(mean, std, config.embed_dim, config.hidden_dim,
                                                      config.attention_dim, config.masked, config.denoise,
                                                      config.present_correction))
    pose_dim = len(config.columns)
    if config.architecture == "mhu":
        predictor = MotionPredictor(pose_dim, config.embed_dim, config.hidden_dim, config.attention_dim,
                                    config.context, config.features, config.num_labels)
    else:
        predictor = BASELINES[config.architecture](pose_dim, config.hidden_dim)
    lo, hi = stats if stats is not None else (torch.zeros(pose_dim), torch.ones(pose_dim))
    return ExpmapForecaster(predictor, config.columns, lo, hi)


def load_state(path):
    """A trainer checkpoint's saved state; ModelFileError for one without a model config (not supported)."""
    state = torch.load(path, weights_only=False)
    if "model_config" not in state:
        raise ModelFileError(f"{path}: the checkpoint has no model_config: it was written before checkpoints "
                             "described their model, which is not supported; train it again")
    return state


def load_checkpoint(path):
    """(forecaster in eval mode, checkpoint state) from a trainer checkpoint."""
    state = load_state(path)
    forecaster = build_model(ModelConfig(**state["model_config"]))
    forecaster.load_state_dict(state["forecaster"])
    return forecaster.eval(), state


def weights_from_onnx(path, model, keys=None):
    """`model`'s state_dict (or its entries named in `keys`) filled from an exported ONNX file of the same
    architecture (a warm start).

    The exporter keeps most weights under their module names ("forecaster." + state_dict key); a few it
    stores transposed for a MatMul under generated names, so each missing key takes the one unnamed 2-D
    initializer whose transpose has its shape, and any ambiguity is an error. tests/model/nets/test_positions.py checks
    the rebuilt model against the file's own output.
    """
    import onnx
    from onnx import numpy_helper

    initializers = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(path)).graph.initializer}
    unnamed = {name: array for name, array in initializers.items() if not name.startswith("forecaster.")}
    state = {}
    for key, tensor in model.state_dict().items():
        if keys is not None and key not in keys:
            continue
        if "forecaster." + key in initializers:
            array = initializers["forecaster." + key]
        else:
            matches = [a for a in unnamed.values() if a.ndim == 2 and a.T.shape == tuple(tensor.shape)]
            if len(matches) != 1:
                raise ModelFileError(f"{path}: {len(matches)} initializers could be {key} {tuple(tensor.shape)}")
            array = matches[0].T
        if array.shape != tuple(tensor.shape):
            raise ModelFileError(f"{path}: {key} is {array.shape} there, {tuple(tensor.shape)} here")
        state[key] = torch.from_numpy(array.copy())
    return state


def model_from_onnx(path):
    """The torch model of a positions model file, rebuilt as its training config describes it (dimensions,
    masking, denoising) with the file's weights (`weights_from_onnx`), in eval mode."""
    trained = json.loads(OnnxForecaster(path).metadata.get("training_config", "{}")).get("model")
    if trained is None:
        raise ModelFileError(f"{path}: metadata lacks its training_config, so its architecture is unknown")
    config = ModelConfig("positions", trained["embed_dim"], trained["hidden_dim"], trained["attention_dim"],
                         masked=trained.get("masked", False), denoise=trained.get("denoise", False),
                         present_correction=trained.get("present_correction", False))
    model = build_model(config)
    model.load_state_dict(weights_from_onnx(path, model))
    return model.eval()


def warm_start(model, path):
    """Load into a positions `model` the weights of the positions model file `path` (same dimensions), so
    training starts from what that model knows: e.g. mhu_xyz.onnx, or a camera model.

    The donor is rebuilt as its file describes it (`model_from_onnx`). Where `model` adds the seen-joint
    flags of a masked model, some input weights widen: the donor's columns are copied and the new ones
    start at zero, so on complete clean windows the started model forecasts as the donor does. Modules the
    donor lacks (a present filter, a present correction) keep their initialisation.
    """
    weights = model_from_onnx(path).state_dict()
    state = model.state_dict()
    for key, array in weights.items():
        if state[key].shape == array.shape:
            state[key] = array
        elif state[key].ndim == 2 and state[key].shape[0] == array.shape[0] and state[key].shape[1] > array.shape[1]:
            state[key] = torch.zeros_like(state[key])
            state[key][:, :array.shape[1]] = array
        else:
            raise ModelFileError(f"{path}: {key} is {tuple(array.shape)} there, {tuple(state[key].shape)} here")
    model.load_state_dict(state)
    return model


WARM_START_TOLERANCE = 1e-4  # rad: float32 rounding between torch and onnxruntime is ~1e-6


def expmap_warm_start(forecaster, path, probe_rows, probe_label=None):
    """Load into an exp-map `forecaster` the trained weights of the exp-map model file `path` (same
    architecture, dimensions and labels), so training starts from what that model knows.

    The file's column selection and scaling are folded into its graph, so the forecaster keeps the ones
    computed from this run's training data; if those differ from the file's, the two forecast `probe_rows`
    (N, history, 99 raw rows; `probe_label` (N, 15) for a label model) differently: ModelFileError.
    """
    parameters = dict(forecaster.named_parameters())
    forecaster.load_state_dict(weights_from_onnx(path, forecaster, keys=parameters), strict=False)
    expected = OnnxForecaster(path)(probe_rows, action=probe_label)
    with torch.no_grad():
        got = forecaster.eval()(torch.from_numpy(probe_rows), action=None if probe_label is None
                                else torch.from_numpy(probe_label)).numpy()
    forecaster.train()
    gap = float(abs(got - expected).max())
    if gap > WARM_START_TOLERANCE:
        raise ModelFileError(f"{path}: started from its weights, this run's model forecasts up to {gap:.2g} rad "
                             "away from the file's: it was trained on other data or another [model] scaling")
    return forecaster
