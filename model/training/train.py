"""Training a forecaster on Human3.6M: `skelcast train --config model/configs/mhu_xyz.toml`.

The config's [model] representation picks the trainer: "positions" (`PositionsTrainer`, the node's model
of model/nets/positions.py, e.g. mhu_xyz.toml) or "expmap" (`Trainer`, the paper's model and its baselines on
exp-map rows, model/nets/expmap.py, e.g. mhu_full.toml). Each has its own schema (model/training/train_config.py).

A run directory holds the resolved config (config.json), a metrics log (metrics.jsonl: one line per
logged step with the loss and the training seconds so far; validation lines carry the subject-11 error,
MPJPE in mm for positions, the Euler error for exp-map) and checkpoint.pt (the ModelConfig of
model/nets/checkpoint.py, model, optimiser, schedule, sampler state), written every `checkpoint_every`
steps; `--resume` continues from it exactly. With `[train] average_decay`, what is validated, saved as
the checkpoint's "forecaster" and so exported is an exponential moving average of the trained weights.
A batch whose loss is not finite gives no update; it is logged and counted (`skipped_updates`), and
MAX_NONFINITE_IN_A_ROW of them in a row stop the run.
"""

import json
import logging
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm import tqdm

from skelcast.model.data.mocap import H36M_ACTIONS, h36m_positions, load_h36m_subjects, sample_windows, sliding_windows
from skelcast.model.data.real import load_real
from skelcast.model.data.real_splits import split_by_subjects, split_tracks, windows_of
from skelcast.model.data.sensor import Camera
from skelcast.model.evaluation.evaluate import evaluate
from skelcast.model.evaluation.evaluate_positions import evaluate_positions
from skelcast.model.evaluation.evaluate_real import score_real
from skelcast.model.nets.checkpoint import build_model, expmap_warm_start, load_state, warm_start
from skelcast.model.nets.expmap import change_activity, normalisation_stats, training_loss
from skelcast.model.nets.positions import canonical_windows, feature_stats, positions_loss
from skelcast.model.runtime.contract import POSITIONS_HORIZON
from skelcast.model.runtime.tomlconfig import ConfigError, with_defaults
from skelcast.model.training.augment import augment, mix_real
from skelcast.model.training.train_config import (
    POSITIONS_SCHEMA,
    TRAIN_SCHEMA,
    check_augmentation,
    load_train_config,
    model_config,
)

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "checkpoint.pt"
MAX_NONFINITE_IN_A_ROW = 10  # a single bad batch is skipped and logged; a run that keeps failing stops
VALIDATION_DEPTH_NOISE = 0.02  # of the camera a camera-trained model is also validated through, 3 m away
STATS_STRIDE = 10  # frames between the windows the positions feature statistics are taken over


def validate(forecaster, config):
    """Subject-11 Euler error (8 protocol windows per action) of the forecaster, as evaluate() returns it."""
    forecaster.eval()

    def predict(history, action=None):
        with torch.no_grad():
            return forecaster(torch.from_numpy(history), action=None if action is None
                              else torch.from_numpy(action)).numpy()

    result = evaluate(predict, config["data"]["h36m_root"], config["data"]["validation_subject"],
                      labelled=config["model"]["labels"])
    forecaster.train()
    return result


def config_differences(saved, current):
    """"[section] key: saved -> current" for each key that differs, threads aside (a machine setting)."""
    return [f"[{section}] {key}: {saved[section].get(key)!r} -> {value!r}"
            for section, keys in current.items() for key, value in keys.items()
            if key != "threads" and saved.get(section, {}).get(key) != value]


class Trainer:
    """The exp-map trainer; `PositionsTrainer` swaps the data, model, loss and validation hooks."""

    def __init__(self, config, run_dir):
        self.config, self.run_dir = config, Path(run_dir)
        train = config["train"]
        torch.manual_seed(train["seed"])
        torch.set_num_threads(train["threads"])
        self.rng = np.random.default_rng(train["seed"])
        self.setup()
        if train["optimizer"] == "sgd":
            self.optimizer = torch.optim.SGD(self.forecaster.parameters(), lr=train["learning_rate"],
                                             momentum=train["momentum"])
        else:
            self.optimizer = torch.optim.Adam(self.forecaster.parameters(), lr=train["learning_rate"])
        self.schedule = torch.optim.lr_scheduler.StepLR(self.optimizer, train["decay_every"], train["decay_rate"])
        if not 0.0 <= train["average_decay"] < 1.0:
            raise ConfigError(f"[train] average_decay must be in [0, 1), got {train['average_decay']}")
        # The evaluated and exported weights: from one checkpoint to the next the validation error at
        # 1000 ms moved by up to 0.1 (docs/history.md); an average of the recent weights is steadier.
        self.average = (AveragedModel(self.forecaster, multi_avg_fn=get_ema_multi_avg_fn(train["average_decay"]))
                        if train["average_decay"] else None)
        self.step = 0
        self.elapsed = 0.0  # training seconds over all sessions of this run
        self.skipped_updates = 0  # batches whose loss was not finite: no update from them

    def setup(self):
        """self.sequences (training data), self.model_config and self.forecaster."""
        config = self.config
        sequences = load_h36m_subjects(config["data"]["h36m_root"], config["data"]["train_subjects"], H36M_ACTIONS)
        self.sequences = list(sequences.values())
        self.lengths = np.array([len(sequence) for sequence in self.sequences])
        self.actions = np.array([H36M_ACTIONS.index(action) for _, action, _ in sequences])
        self.labels = np.eye(len(H36M_ACTIONS), dtype=np.float32)[self.actions]  # one-hot per sequence
        change = config["augment"]["activity_change"]
        if not 0.0 <= change <= 1.0 or (change and not config["model"]["labels"]):
            raise ConfigError(f"[augment] activity_change is a share in [0, 1] of a label model's windows "
                              f"([model] labels = true), got {change}")
        if config["augment"]["blend_rows"] < 1:
            raise ConfigError(f"[augment] blend_rows is a number of rows, at least 1, got {config['augment']['blend_rows']}")
        if config["data"]["future_chunk"] < 0:
            raise ConfigError(f"[data] future_chunk is a number of rows (0: the whole future in one call), "
                              f"got {config['data']['future_chunk']}")
        columns, lo, hi = normalisation_stats(self.sequences, config["model"]["scaling"])
        self.model_config = model_config(config, columns)
        self.forecaster = build_model(self.model_config, (lo, hi))
        donor = config["train"]["init_from"]
        if donor:
            if not donor.is_file():
                raise ConfigError(f"[train] init_from: model file {donor} does not exist")
            probe = self.sequences[0][None, :config["data"]["history"]].astype(np.float32)
            expmap_warm_start(self.forecaster, donor, probe, self.labels[:1] if config["model"]["labels"] else None)

    @property
    def evaluated(self):
        """The forecaster that is validated and exported: the weights' moving average, if there is one."""
        return self.forecaster if self.average is None else self.average.module

    def batch_loss(self, windows, sequence_ids):
        labels = None
        if self.config["model"]["labels"]:
            windows, sequence_ids = self.changed_activities(windows, sequence_ids)
            labels = torch.from_numpy(self.labels[sequence_ids])
        return training_loss(self.forecaster, torch.from_numpy(windows), self.config, self.rng, labels)

    def changed_activities(self, windows, sequence_ids):
        """(windows, the sequence whose activity each one's future and label are): [augment] activity_change of
        them given the future of a window of another activity (model/nets/expmap.py change_activity)."""
        changed = np.flatnonzero(self.rng.random(len(windows)) < self.config["augment"]["activity_change"])
        if not len(changed):
            return windows, sequence_ids
        others, picks = [], []
        for own in self.actions[sequence_ids[changed]]:
            candidates = np.flatnonzero((self.actions != own) & (self.lengths >= windows.shape[1]))
            other = self.rng.choice(candidates)
            start = self.rng.integers(0, self.lengths[other] - windows.shape[1] + 1)
            others.append(self.sequences[other][start:start + windows.shape[1]])
            picks.append(other)
        windows, sequence_ids = windows.copy(), sequence_ids.copy()
        windows[changed] = change_activity(windows[changed], np.stack(others), self.config["data"]["history"],
                                           self.config["augment"]["blend_rows"])
        sequence_ids[changed] = picks
        return windows, sequence_ids

    def validate(self):
        """(validation record for the metrics log, one-line summary for the progress bar)."""
        result = validate(self.evaluated, self.config)
        return {"validation_euler": result["mean"]["model"]}, " ".join(f"{e:.3f}" for e in result["mean"]["model"])

    @property
    def checkpoint_path(self):
        return self.run_dir / CHECKPOINT_NAME

    def save(self):
        state = {
            "step": self.step,
            "elapsed": self.elapsed,
            "skipped_updates": self.skipped_updates,
            "model_config": asdict(self.model_config),  # what evaluate and export build the forecaster from
            "forecaster": self.evaluated.state_dict(),  # ... and load the weights of
            "optimizer": self.optimizer.state_dict(),
            "schedule": self.schedule.state_dict(),
            "rng": self.rng.bit_generator.state,
            "config": json.loads(json.dumps(self.config, default=str)),
        }
        if self.average is not None:
            state["trained_forecaster"] = self.forecaster.state_dict()
            state["averaged_steps"] = self.average.n_averaged.item()
        tmp = self.checkpoint_path.with_suffix(".tmp")
        torch.save(state, tmp)
        tmp.replace(self.checkpoint_path)

    def resume(self):
        state = load_state(self.checkpoint_path)
        schema = POSITIONS_SCHEMA if self.config["model"]["representation"] == "positions" else TRAIN_SCHEMA
        differs = config_differences(with_defaults(state["config"], schema),
                                     json.loads(json.dumps(self.config, default=str)))
        if differs:
            raise ConfigError(f"{self.checkpoint_path} was trained with another config ({', '.join(differs)}): "
                              "resume with the same config and --set overrides")
        if self.average is None:
            self.forecaster.load_state_dict(state["forecaster"])
        else:
            self.forecaster.load_state_dict(state["trained_forecaster"])
            self.average.module.load_state_dict(state["forecaster"])
            self.average.n_averaged.fill_(state["averaged_steps"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.schedule.load_state_dict(state["schedule"])
        self.rng.bit_generator.state = state["rng"]
        self.step = state["step"]
        self.elapsed = state["elapsed"]
        self.skipped_updates = state["skipped_updates"]
        log_path = self.run_dir / "metrics.jsonl"
        if log_path.exists():  # lines a stopped session wrote after its last checkpoint are redone
            kept = [line for line in log_path.read_text().splitlines() if json.loads(line)["step"] <= self.step]
            log_path.write_text("".join(line + "\n" for line in kept))

    def train_step(self):
        data, train = self.config["data"], self.config["train"]
        windows, picks = sample_windows(self.sequences, data["history"] + data["future"], train["batch_size"], self.rng)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=train["precision"] == "bf16"):
            loss = self.batch_loss(windows, picks[:, 0])
        if not torch.isfinite(loss):  # no update from this batch; the schedule still counts it
            self.schedule.step()
            self.step += 1
            return loss.item(), math.nan
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.forecaster.parameters(), train["clip_norm"])
        self.optimizer.step()
        if self.average is not None:
            self.average.update_parameters(self.forecaster)
        self.schedule.step()
        self.step += 1
        return loss.item(), grad_norm.item()

    def run(self, steps=None, log_every=50):
        """Train until `steps` (default: the config's); returns the last validation record."""
        train = self.config["train"]
        target = train["steps"] if steps is None else steps
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.json").write_text(json.dumps(self.config, indent=2, default=str))
        with open(self.run_dir / "metrics.jsonl", "a") as metrics:
            started, result, latest = time.perf_counter() - self.elapsed, None, "n/a"
            bar = tqdm(total=target, initial=self.step, desc=self.run_dir.name, dynamic_ncols=True)
            losses, in_a_row = [], 0
            while self.step < target:
                loss, grad_norm = self.train_step()
                self.elapsed = time.perf_counter() - started
                if math.isfinite(loss):
                    losses.append(loss)
                    in_a_row = 0
                else:
                    self.skipped_updates, in_a_row = self.skipped_updates + 1, in_a_row + 1
                    log.warning("step %d: training loss %s, update skipped (%d so far)", self.step, loss,
                                self.skipped_updates)
                    if in_a_row >= MAX_NONFINITE_IN_A_ROW:
                        raise FloatingPointError(f"training loss not finite for {in_a_row} steps in a row, up to "
                                                 f"step {self.step}: the run diverged")
                record = None
                if self.step % log_every == 0:
                    record = {"step": self.step, "loss": float(np.mean(losses)) if losses else math.nan,
                              "grad_norm": grad_norm, "lr": self.schedule.get_last_lr()[0], "seconds": self.elapsed,
                              "skipped_updates": self.skipped_updates}
                    losses = []
                if self.step % train["validate_every"] == 0 or self.step == target:
                    result, latest = self.validate()
                    record = (record or {"step": self.step}) | result
                if record:
                    metrics.write(json.dumps(record) + "\n")
                    metrics.flush()
                if self.step % train["checkpoint_every"] == 0 or self.step == target:
                    self.save()
                bar.set_postfix_str(f"loss {loss:.4f} val {latest}")
                bar.update(1)
        bar.close()
        return result


class PositionsTrainer(Trainer):
    """The node's model: canonical 17-joint world positions (model/nets/positions.py), validated by MPJPE."""

    def setup(self):
        data = self.config["data"]
        sequences = load_h36m_subjects(data["h36m_root"], data["train_subjects"], H36M_ACTIONS,
                                       loader=h36m_positions)
        self.sequences = list(sequences.values())
        windows = np.concatenate([sliding_windows(s, data["history"] + data["future"], STATS_STRIDE)
                                  for s in self.sequences])
        canonical = canonical_windows(torch.from_numpy(windows), data["history"])
        self.model_config = model_config(self.config)
        self.forecaster = build_model(self.model_config, feature_stats(canonical[:, :data["history"]]))
        check_augmentation(self.config["augment"], data["history"])
        if self.config["train"]["precision"] != "fp32":  # canonical frames are metres rotated by matmuls
            raise ConfigError("[train] precision: a positions model trains in fp32 only (bf16 is measured for "
                              f"the exp-map models), got {self.config['train']['precision']!r}")
        self.real, self.real_validation = real_training_windows(data["real_root"], data["real_share"],
                                                                data["real_validation_subjects"])
        donor = self.config["train"]["init_from"]
        if donor:  # the donor's feature statistics come with its weights
            if not donor.is_file():
                raise ConfigError(f"[train] init_from: model file {donor} does not exist")
            warm_start(self.forecaster, donor)

    def batch_loss(self, windows, sequence_ids):  # one subject-agnostic model: the sequence does not matter
        data, augmentation, weights = self.config["data"], self.config["augment"], self.config["loss"]
        observed, clean = augment(windows, data["history"], self.rng, augmentation["noise_m"],
                                  augmentation["missing_prob"], (augmentation["scale_min"], augmentation["scale_max"]),
                                  augmentation["camera_prob"], augmentation["short_history_prob"],
                                  augmentation["min_history"], augmentation["clean_prob"], augmentation["still_prob"])
        if self.real is not None:
            observed, clean = mix_real(observed, clean, self.real, data["real_share"], data["history"], self.rng,
                                       augmentation["short_history_prob"], augmentation["min_history"],
                                       augmentation["still_prob"], augmentation["real_turn_deg"],
                                       augmentation["real_mirror_prob"])
        return positions_loss(self.forecaster, torch.from_numpy(observed.astype(np.float32)),
                              torch.from_numpy(clean.astype(np.float32)), data["history"], weights["mse_weight"],
                              weights["gram_weight"], weights["present_weight"])

    def validate(self):
        forecaster = self.evaluated.eval()

        def predict(history):
            with torch.no_grad():
                out = forecaster(torch.from_numpy(history), POSITIONS_HORIZON)
            return (out[0] if isinstance(out, tuple) else out).numpy()  # (forecast, present) of a denoising model

        data = self.config["data"]
        world = evaluate_positions(predict, data["h36m_root"], data["validation_subject"])["mean"]["world"]["model"]
        record, summary = {"validation_mpjpe_mm": world}, " ".join(f"{e:.0f}" for e in world)
        if self.config["augment"]["camera_prob"]:  # a model trained for cameras is also scored through one
            camera = Camera.for_evaluation(VALIDATION_DEPTH_NOISE)
            seen = evaluate_positions(predict, data["h36m_root"], data["validation_subject"], camera=camera)
            record["validation_camera_mpjpe_mm"] = seen["mean"]["world"]["model"]
            summary += " camera " + " ".join(f"{e:.0f}" for e in record["validation_camera_mpjpe_mm"])
        if self.real_validation:  # real subjects kept out of training, the recorded future as the truth
            scored = score_real(predict, self.real_validation)["pooled"]
            record["validation_real_mpjpe_mm"] = scored["model"]
            record["validation_real_zero_velocity_mm"] = scored["zero_velocity"]
            summary += (f" real {scored['model'][-1]:.0f} (zero-velocity {scored['zero_velocity'][-1]:.0f}) "
                        "at 400 ms")
        forecaster.train()
        return record, summary


def real_training_windows(root, share, validation_subjects=()):
    """((n, 40, 17, 3) windows of the real recordings' train split less `validation_subjects`,
    {source: windows} of those subjects), or (None, {}) when the config uses none."""
    if not share:
        return None, {}
    if not 0.0 < share <= 1.0:
        raise ConfigError(f"[data] real_share is a fraction of each batch in [0, 1], got {share}")
    if not root or not Path(root).is_dir():
        raise ConfigError(f"[data] real_root: {root} is not a folder of real recordings (real_share = {share})")
    tracks = split_tracks(load_real(root), "train")
    known = {t.subject for ts in tracks.values() for t in ts}
    unknown = sorted(set(validation_subjects) - known)
    if unknown:
        raise ConfigError(f"[data] real_validation_subjects: {', '.join(unknown)} not among the train split's "
                          f"subjects of {root}")
    training, validation = split_by_subjects(tracks, set(validation_subjects))
    windows = np.concatenate(list(windows_of(training, stride=1).values()))
    validation = {source: w for source, w in windows_of(validation).items() if len(w)}
    log.info("real recordings: %d training windows from %s, %d validation windows of %s", len(windows), root,
             sum(len(w) for w in validation.values()), ", ".join(validation_subjects) or "no subject")
    return windows, validation


def open_run(config_path, overrides=(), run_dir=None, resume=False, threads=None):
    """The trainer of a run directory (default runs/<config name>): a new run, or with `resume` the one there.

    `overrides` are (section, key, value) triples applied to the config file's keys (model/runtime/tomlconfig.py).
    A new run never overwrites a checkpoint, and resume needs one: FileExistsError / FileNotFoundError.
    """
    config = load_train_config(config_path, overrides)
    if threads:
        config["train"]["threads"] = threads
    run_dir = Path(run_dir) if run_dir else Path("runs") / Path(config_path).stem
    checkpoint = run_dir / CHECKPOINT_NAME
    if resume and not checkpoint.exists():
        raise FileNotFoundError(f"nothing to resume: {checkpoint} does not exist")
    if not resume and checkpoint.exists():
        raise FileExistsError(f"{run_dir} already holds a run: pass --resume or another --run-dir")
    trainer = (PositionsTrainer if config["model"]["representation"] == "positions" else Trainer)(config, run_dir)
    if resume:
        trainer.resume()
        log.info("resumed %s at step %d", run_dir, trainer.step)
    return trainer
