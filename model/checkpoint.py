"""A trainer checkpoint's model: the `ModelConfig` it carries and the one `build_model` that builds it (torch).

`Trainer.save` (model/train.py) writes checkpoint.pt with "model_config" (a ModelConfig as a dict) beside
the weights ("forecaster"), as nanoGPT saves its GPTConfig: export and evaluation rebuild the forecaster
from that entry and the weights alone, without the trainer, its config schema or the training data.
Checkpoints written before they carried a ModelConfig are not supported: `load_state` refuses them.
"""

from dataclasses import dataclass

import torch
from skelcast.model.contract import ModelFileError
from skelcast.model.expmap import ExpmapForecaster
from skelcast.model.mhu import MotionPredictor
from skelcast.model.positions import POSE_DIM, PositionsPredictor, WorldPositionsModel
from skelcast.model.rnn_baselines import BASELINES


@dataclass(frozen=True)
class ModelConfig:
    """What a forecaster is, its weights and normalisation buffers aside."""

    representation: str  # "positions" (the node's model) or "expmap" (the paper's)
    embed_dim: int
    hidden_dim: int
    attention_dim: int
    architecture: str = "mhu"  # exp-map: or a baseline of model/rnn_baselines.py, which reads hidden_dim only
    context: str = "attention"  # exp-map MHU: or "encoder" (MHU-MSE, MHU-Gram)
    features: str | None = None  # exp-map MHU: its skeleton x (mhu.FEATURES); the positions x is fixed
    num_labels: int = 0  # exp-map MHU: the activities it is conditioned on (Sec. 4.3)
    columns: tuple[int, ...] | None = None  # exp-map: the modelled columns of the 99, in the model's order
    masked: bool = False  # positions: takes NaN for unseen joints and frames (model/positions.py)
    denoise: bool = False  # positions: estimates the present pose, a second output


def build_model(config, stats=None):
    """The forecaster `config` describes, with freshly initialised weights.

    `stats` are the values of its normalisation buffers, measured on the training data: (lo, hi) per
    modelled column for exp-map, (feature_mean, feature_std) for positions. Without them the buffers are
    placeholders of the right shape, for a checkpoint's state_dict to fill.
    """
    if config.representation == "positions":
        mean, std = stats if stats is not None else (torch.zeros(2 * POSE_DIM), torch.ones(2 * POSE_DIM))
        return WorldPositionsModel(PositionsPredictor(mean, std, config.embed_dim, config.hidden_dim,
                                                      config.attention_dim, config.masked, config.denoise))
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
