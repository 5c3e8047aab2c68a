"""A training config (`skelcast train --config model/configs/*.toml`): the schema of each representation and
the checks the schema cannot make.

The config's [model] representation picks the schema: POSITIONS_SCHEMA for the node's positions model
(model/nets/positions.py), TRAIN_SCHEMA for the paper's exp-map model and its baselines (model/nets/expmap.py).
`load_train_config` reads and checks a file, `model_config` turns its [model] table into the ModelConfig a
checkpoint carries (model/nets/checkpoint.py), `check_augmentation` checks a positions config's [augment].
"""

import tomllib
from pathlib import Path

from skelcast.model.data.mocap import H36M_ACTIONS
from skelcast.model.nets.checkpoint import ModelConfig
from skelcast.model.nets.expmap import BLEND_ROWS
from skelcast.model.nets.mhu import FEATURES
from skelcast.model.nets.rnn_baselines import BASELINES
from skelcast.model.runtime.tomlconfig import ConfigError, Key, load_toml

REPRESENTATIONS = ("expmap", "positions")
ARCHITECTURES = ("mhu", *BASELINES)  # the paper's model, or one of its competitors (model/nets/rnn_baselines.py)
TRAIN_SCHEMA = {
    "data": {
        "h36m_root": Key(Path),
        "train_subjects": Key(list, item=int),
        "validation_subject": Key(int),
        "history": Key(int),
        "future": Key(int),
        # rows decoded per call, each call observing the last `history` rows, observed or decoded, as motion
        # transfer generates (model/nets/expmap.py decode_in_chunks); 0 = the whole future in one call
        "future_chunk": Key(int, default=0),
    },
    "model": {
        "representation": Key(str, REPRESENTATIONS),
        "architecture": Key(str, ARCHITECTURES),
        "context": Key(str, ("attention", "encoder")),
        "scaling": Key(str, ("minmax", "sigma3")),
        "features": Key(str, FEATURES),
        "labels": Key(bool),
        "embed_dim": Key(int),
        "hidden_dim": Key(int),
        "attention_dim": Key(int),
    },
    "loss": {
        "mse_weight": Key(float),
        "gram_weight": Key(float),
        "speed_weight": Key(float, default=0.0),  # an exp-map model: model/nets/expmap.py speed_loss
    },
    "augment": {
        "pose_offset": Key(float),
        # the offset fades out of the future over blend_rows (model/nets/expmap.py offset_poses): a transfer generator's
        "offset_fades": Key(bool, default=False),
        # a label model: the share of training windows whose future (and label) is another activity's
        # (model/nets/expmap.py change_activity)
        "activity_change": Key(float, default=0.0),
        # rows over which a changed future moves from the observed pose to the other activity's own
        "blend_rows": Key(int, default=BLEND_ROWS),
    },
    "train": {
        "steps": Key(int),
        "batch_size": Key(int),
        "learning_rate": Key(float),
        "optimizer": Key(str, ("sgd", "adam")),
        "momentum": Key(float),  # SGD only
        "decay_every": Key(int),
        "decay_rate": Key(float),
        "clip_norm": Key(float),
        "average_decay": Key(float),  # of the weights' moving average; 0 = validate and export the weights as trained
        "seed": Key(int),
        "validate_every": Key(int),
        "checkpoint_every": Key(int),
        "threads": Key(int),
        # "bf16": the training forward pass under bfloat16 autocast (AMX), about half the step time of the
        # recurrent baselines on the development machine; validation and export stay float32
        "precision": Key(str, ("fp32", "bf16"), default="fp32"),
        # a model file (.onnx) of the same representation and dimensions whose weights training starts from
        # (a positions model: model/nets/checkpoint.py warm_start; an exp-map one: expmap_warm_start); "" = none
        "init_from": Key(Path, optional=True, default=""),
    },
}


POSITIONS_SCHEMA = {
    "data": {**{name: key for name, key in TRAIN_SCHEMA["data"].items() if name != "future_chunk"},
             # real depth-camera recordings (model/data/real.py) whose train split (model/data/real_splits.py
             # TEST_SUBJECTS) replaces `real_share` of each batch, the recorded future as the target; "" = none
             "real_root": Key(Path, optional=True, default=""),
             "real_share": Key(float, default=0.0),
             # train-split subjects (e.g. "precog-6") kept out of the real training windows and scored at each
             # validation instead; the test split is never scored during training
             "real_validation_subjects": Key(list, item=str, default=[])},
    "model": {**{name: key for name, key in TRAIN_SCHEMA["model"].items()
                 if name not in ("architecture", "context", "scaling", "features", "labels")},
              "masked": Key(bool),  # NaN joints and frames in history, filled and flagged in the graph
              "denoise": Key(bool),  # a `present` output, and decoding from it
              "present_correction": Key(bool)},  # denoise: an MLP over all joints corrects the filtered present
    "loss": {"mse_weight": Key(float), "gram_weight": Key(float), "present_weight": Key(float)},
    "augment": {
        "noise_m": Key(float),
        "missing_prob": Key(float),
        "scale_min": Key(float),
        "scale_max": Key(float),
        "camera_prob": Key(float),
        "short_history_prob": Key(float),
        "min_history": Key(int),
        "clean_prob": Key(float),
        "still_prob": Key(float, default=0.0),  # a window's last pose held throughout (model/training/augment.py)
        # the real windows turned about the vertical by up to this and mirrored with this probability
        # (model/training/augment.py turn_and_mirror)
        "real_turn_deg": Key(float, default=0.0),
        "real_mirror_prob": Key(float, default=0.0),
    },
    "train": TRAIN_SCHEMA["train"],
}


def load_train_config(path, overrides=()):
    """A training config, checked against the schema of its [model] representation, with `overrides`
    ((section, key, value) triples, model/runtime/tomlconfig.py) applied first."""
    try:
        representation = tomllib.loads(Path(path).read_text())["model"]["representation"]
    except (OSError, ValueError, KeyError, TypeError):
        representation = None  # load_toml names the problem
    if isinstance(representation, str) and representation not in REPRESENTATIONS:
        # Checked first: the schema it picks depends on it, and the other one would name other keys.
        raise ConfigError(f"{Path(path).resolve()}: [model] representation must be one of "
                          f"{list(REPRESENTATIONS)}, got {representation!r}")
    return load_toml(path, POSITIONS_SCHEMA if representation == "positions" else TRAIN_SCHEMA, overrides)


def model_config(config, columns=None):
    """The ModelConfig of a training config's [model]; an exp-map model also needs its modelled `columns`."""
    m = config["model"]
    dims = {"embed_dim": m["embed_dim"], "hidden_dim": m["hidden_dim"], "attention_dim": m["attention_dim"]}
    if m["representation"] == "positions":
        return ModelConfig("positions", **dims, masked=m["masked"], denoise=m["denoise"],
                           present_correction=m["present_correction"])
    if m["architecture"] != "mhu" and m["labels"]:
        raise ConfigError(f"[model] labels: only the MHU takes activity labels, not {m['architecture']!r}")
    return ModelConfig("expmap", **dims, architecture=m["architecture"], context=m["context"], features=m["features"],
                       num_labels=len(H36M_ACTIONS) if m["labels"] else 0, columns=tuple(int(c) for c in columns))


def check_augmentation(augment, history_len):
    """ConfigError naming the [augment] key of a positions config whose value cannot be used."""
    for key in ("missing_prob", "camera_prob", "short_history_prob", "clean_prob", "still_prob", "real_mirror_prob"):
        if not 0.0 <= augment[key] <= 1.0:
            raise ConfigError(f"[augment] {key} is a probability in [0, 1], got {augment[key]}")
    if not 0.0 <= augment["real_turn_deg"] <= 180.0:
        raise ConfigError(f"[augment] real_turn_deg is an angle in [0, 180] degrees, got {augment['real_turn_deg']}")
    if not 2 <= augment["min_history"] <= history_len:
        raise ConfigError(f"[augment] min_history must be in [2, {history_len}] frames, got {augment['min_history']}")
