"""The trainer, checkpoints and ONNX export on real Human3.6M windows (small models, a few steps)."""

import copy
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from skelcast.model.data.mocap import sample_windows
from skelcast.model.evaluation.evaluate import evaluate
from skelcast.model.nets.checkpoint import ModelConfig, load_checkpoint
from skelcast.model.nets.expmap import offset_poses, training_loss
from skelcast.model.runtime.contract import ModelFileError
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.runtime.skeleton import MIRRORED_JOINTS
from skelcast.model.runtime.tomlconfig import ConfigError, parse_override, with_defaults
from skelcast.model.training.augment import augment, mix_real, turn_and_mirror
from skelcast.model.training.export import export_onnx
from skelcast.model.training.train import Trainer
from skelcast.model.training.train_config import TRAIN_SCHEMA, load_train_config

ROOT = Path(__file__).resolve().parents[3]
CONFIGS = ROOT / "model" / "configs"
SHIPPED = ROOT / "model" / "weights" / "mhu_h36m.onnx"
# The shipped model's bar: the full model's relative margin over zero-velocity in the paper's Table 1 (subject 5).
PAPER_MARGINS = {80: 0.025, 160: 0.042, 320: 0.056, 400: 0.058, 560: 0.056, 1000: 0.027}


def small_config(h36m_root, name="mhu_full.toml", **train):
    config = load_train_config(CONFIGS / name)
    config["data"]["h36m_root"] = h36m_root
    config["model"].update(embed_dim=32, hidden_dim=32, attention_dim=32)
    config["train"].update(batch_size=16, validate_every=10_000, checkpoint_every=5, threads=1, **train)
    return config


def losses(run_dir):
    return [r["loss"] for r in map(json.loads, (run_dir / "metrics.jsonl").read_text().splitlines()) if "loss" in r]


def test_shipped_training_configs_load():
    for name in ("mhu_full.toml", "mhu_mse.toml", "mhu_gram.toml", "mhu_full_velocity.toml"):
        config = load_train_config(CONFIGS / name)
        assert config["train"]["steps"] == 20000 and config["train"]["batch_size"] == 80
        assert config["data"]["train_subjects"] == [1, 6, 7, 8, 9]
        assert config["augment"]["pose_offset"] == 0.0  # the paper has no augmentation
    assert load_train_config(CONFIGS / "mhu_mse.toml")["loss"]["gram_weight"] == 0.0


def test_training_config_errors_name_the_key(tmp_path):
    text = (CONFIGS / "mhu_full.toml").read_text().replace("train_subjects = [1, 6, 7, 8, 9]",
                                                           'train_subjects = [1, "six"]')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"\[data\] train_subjects\[1\] must be int"):
        load_train_config(path)


@pytest.mark.slow
@pytest.mark.slow
@pytest.mark.slow
@pytest.mark.slow
@pytest.mark.parametrize("name,rate", [("mhu_full.toml", 0.05), ("mhu_mse.toml", 0.05), ("mhu_gram.toml", 0.05),
                                       ("mhu_full_velocity.toml", 0.003)])
def test_a_few_steps_lower_the_loss_on_real_data(h36m_root, tmp_path, name, rate):
    config = small_config(h36m_root, name, learning_rate=rate)
    trainer = Trainer(config, tmp_path / "run")
    fixed = torch.from_numpy(sample_windows(trainer.sequences, 40, 64, np.random.default_rng(99))[0])
    with torch.no_grad():
        before = training_loss(trainer.forecaster, fixed, config).item()
    for _ in range(30):
        trainer.train_step()
    with torch.no_grad():
        after = training_loss(trainer.forecaster, fixed, config).item()
    assert after < 0.97 * before, (before, after)  # from a near-zero-velocity start the first gains are small


@pytest.mark.slow
def test_resume_continues_exactly(h36m_root, tmp_path, straight_and_resumed):
    straight, second = straight_and_resumed(Trainer, small_config(h36m_root), stop=10, total=20)
    assert losses(tmp_path / "resumed") == losses(tmp_path / "straight")
    for a, b in zip(straight.forecaster.state_dict().values(), second.forecaster.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.slow
def test_export_matches_torch_on_real_windows(h36m_root, tmp_path):
    config = small_config(h36m_root)
    trainer = Trainer(config, tmp_path / "run")
    trainer.run(steps=5)
    out = tmp_path / "model.onnx"
    metadata = export_onnx(trainer.checkpoint_path, out, validation={"mean": {"model": [0.1]}})
    forecaster, _ = load_checkpoint(trainer.checkpoint_path)
    onnx_model = OnnxForecaster(out)
    windows = np.stack([s[100:130] for s in trainer.sequences[:7]])  # N = 7: the batch axis is dynamic
    with torch.no_grad():
        expected = forecaster(torch.from_numpy(windows)).numpy()
    got = onnx_model(windows)
    assert got.shape == (7, 25, 99) and got.dtype == np.float32
    assert np.abs(got - expected).max() < 1e-4
    for key in ("representation", "fps", "history", "horizon", "trained_on", "training_config", "git_commit",
                "validation"):
        assert onnx_model.metadata[key] == metadata[key]
    assert onnx_model.metadata_json("validation") == {"mean": {"model": [0.1]}}
    assert json.loads(onnx_model.metadata["training_config"])["model"]["embed_dim"] == 32
    # The unmodelled root channels repeat the last observed frame.
    np.testing.assert_array_equal(got[:, :, :6], np.repeat(windows[:, -1:, :6], 25, axis=1))


def test_pose_offset_shifts_each_window_by_a_constant_and_keeps_its_motion():
    poses = torch.randn(4, 40, 6)
    shifted = offset_poses(poses, np.random.default_rng(0), 0.3)
    shift = shifted - poses
    torch.testing.assert_close(shift, shift[:, :1].expand_as(shift))  # constant over time: same motion
    assert shift[:, 0].std() > 0.1 and not torch.allclose(shift[0, 0], shift[1, 0])  # per window and column
    faded = offset_poses(poses, np.random.default_rng(0), 0.3, fade_after=30, blend_rows=4) - poses  # offset_fades
    torch.testing.assert_close(faded[:, :30], shift[:, :30])  # the history keeps the whole offset
    torch.testing.assert_close(faded[:, 30], 0.75 * shift[:, 30])  # then it fades out over blend_rows rows
    assert faded[:, 33:].abs().max() == 0


def test_pose_offset_applies_in_training_only(h36m_root):
    config = small_config(h36m_root, "mhu_full_velocity.toml")
    config["augment"]["pose_offset"] = 0.3
    trainer = Trainer(config, "unused")
    windows = torch.from_numpy(sample_windows(trainer.sequences, 40, 16, np.random.default_rng(1))[0])
    with torch.no_grad():
        plain = training_loss(trainer.forecaster, windows, config).item()
        again = training_loss(trainer.forecaster, windows, config).item()
        augmented = training_loss(trainer.forecaster, windows, config, np.random.default_rng(2)).item()
    assert plain == again and augmented != plain


def test_overrides_replace_keys_and_are_checked_like_the_file():
    overrides = [parse_override('model.context="encoder"'), parse_override("loss.gram_weight=0"),
                 parse_override("data.h36m_root='elsewhere'")]
    config = load_train_config(CONFIGS / "mhu_full.toml", overrides)
    assert config["model"]["context"] == "encoder" and config["loss"]["gram_weight"] == 0.0
    assert config["data"]["h36m_root"] == (CONFIGS / "elsewhere").resolve()  # relative to the file, as in it
    for text, message in [("model.contexts=1", r"override of \[model\] contexts: the file has no such key"),
                          ('model.context="lstm"', r"\[model\] context must be one of"),
                          ("model.context=encoder", "not a TOML value"),
                          ("context=1", "not section.key=value")]:
        with pytest.raises(ConfigError, match=message):
            load_train_config(CONFIGS / "mhu_full.toml", [parse_override(text)])


@pytest.mark.slow
def test_resume_refuses_another_config(h36m_root, tmp_path):
    config = small_config(h36m_root)
    trainer = Trainer(copy.deepcopy(config), tmp_path / "run")
    trainer.run(steps=2)
    changed = copy.deepcopy(config)
    changed["loss"]["gram_weight"] = 0.0
    changed["train"]["threads"] = 2  # a machine setting: allowed to differ
    with pytest.raises(ConfigError, match=r"\[loss\] gram_weight: 1.0 -> 0.0"):
        Trainer(changed, tmp_path / "run").resume()


@pytest.mark.slow
def test_bf16_precision_trains_under_autocast_and_defaults_to_fp32_for_older_files_and_runs(h36m_root, tmp_path):
    older = tmp_path / "older.toml"  # a config written before the key existed
    older.write_text("".join(line for line in (CONFIGS / "mhu_full.toml").read_text().splitlines(keepends=True)
                             if not line.startswith(("precision", "  "))))
    older_config = load_train_config(older)
    assert older_config["train"]["precision"] == "fp32"
    assert {**older_config["data"], "h36m_root": None} == {
        **load_train_config(CONFIGS / "mhu_full.toml")["data"], "h36m_root": None}
    override = load_train_config(older, [parse_override('train.precision="bf16"')])
    assert override["train"]["precision"] == "bf16"
    with pytest.raises(ConfigError, match=r"\[train\] precision must be one of \['fp32', 'bf16'\], got 'fp16'"):
        load_train_config(CONFIGS / "mhu_full.toml", [parse_override('train.precision="fp16"')])
    config = small_config(h36m_root, "mhu_full.toml", learning_rate=0.003)
    config["model"].update(architecture="erd", hidden_dim=64)
    runs = {}
    for precision in ("fp32", "bf16"):
        config["train"]["precision"] = precision
        runs[precision] = Trainer(copy.deepcopy(config), tmp_path / precision)
        runs[precision].run(steps=20, log_every=10)
    fp32, bf16 = losses(tmp_path / "fp32"), losses(tmp_path / "bf16")
    assert bf16[1] < bf16[0] and fp32[1] < fp32[0]
    assert fp32 != bf16 and np.allclose(fp32, bf16, rtol=0.1)  # same seed and data: only the arithmetic differs
    # A run saved before the key existed resumes as fp32, and refuses to go on in bf16.
    state = torch.load(tmp_path / "fp32" / "checkpoint.pt", weights_only=False)
    del state["config"]["train"]["precision"]
    torch.save(state, tmp_path / "fp32" / "checkpoint.pt")
    config["train"]["precision"] = "fp32"
    Trainer(copy.deepcopy(config), tmp_path / "fp32").resume()
    config["train"]["precision"] = "bf16"
    with pytest.raises(ConfigError, match=r"\[train\] precision: 'fp32' -> 'bf16'"):
        Trainer(config, tmp_path / "fp32").resume()


@pytest.mark.slow
@pytest.mark.parametrize("architecture", ["res_gru", "erd", "lstm3lr"])
def test_each_baseline_trains_a_few_steps_and_lowers_its_loss(h36m_root, tmp_path, architecture):
    config = small_config(h36m_root, "mhu_full.toml", learning_rate=0.003, optimizer="adam")
    config["model"].update(architecture=architecture, hidden_dim=64)
    config["loss"]["gram_weight"] = 0.0
    trainer = Trainer(config, tmp_path / "run")
    assert type(trainer.forecaster.predictor).__name__ == {"res_gru": "ResGRU", "erd": "ERD", "lstm3lr": "LSTM3LR"}[
        architecture]
    fixed = torch.from_numpy(sample_windows(trainer.sequences, 40, 64, np.random.default_rng(99))[0])
    with torch.no_grad():
        before = training_loss(trainer.forecaster, fixed, config).item()
        assert trainer.forecaster(fixed[:, :30], 25).shape == (64, 25, 99)
    for _ in range(30):
        trainer.train_step()
    with torch.no_grad():
        after = training_loss(trainer.forecaster, fixed, config).item()
    assert after < 0.9 * before, (before, after)


def test_res_gru_is_residual():
    from skelcast.model.nets.rnn_baselines import ResGRU

    model = ResGRU(6, 16)
    torch.nn.init.zeros_(model.out.weight)
    torch.nn.init.zeros_(model.out.bias)
    history = torch.randn(3, 30, 6)
    torch.testing.assert_close(model(history, 5), history[:, -1:].expand(3, 5, 6))  # W h = 0: zero-velocity


@pytest.mark.slow
def test_a_checkpoint_rebuilds_from_its_model_config_and_one_without_is_refused(h36m_root, tmp_path):
    config = small_config(h36m_root, "mhu_full.toml", optimizer="adam")
    config["model"].update(architecture="res_gru", hidden_dim=16)
    trainer = Trainer(config, tmp_path / "run")
    trainer.run(steps=1)
    state = torch.load(trainer.checkpoint_path, weights_only=False)
    assert ModelConfig(**state["model_config"]) == trainer.model_config
    assert trainer.model_config.architecture == "res_gru" and 0 < len(trainer.model_config.columns) < 93
    forecaster, _ = load_checkpoint(trainer.checkpoint_path)
    assert type(forecaster.predictor).__name__ == "ResGRU"
    assert forecaster.select.argmax(dim=0).tolist() == list(trainer.model_config.columns)

    del state["model_config"]  # as checkpoints were written before they carried one
    torch.save(state, trainer.checkpoint_path)
    with pytest.raises(ModelFileError, match="has no model_config: .* not supported"):
        load_checkpoint(trainer.checkpoint_path)
    with pytest.raises(ModelFileError, match="has no model_config"):
        Trainer(config, tmp_path / "run").resume()


def test_a_changed_activity_continues_the_observed_pose_and_becomes_the_other_activity():
    from skelcast.model.nets.expmap import BLEND_ROWS, change_activity

    rng = np.random.default_rng(3)
    windows, others = rng.normal(size=(2, 4, 40, 99)).astype(np.float32)
    changed = change_activity(windows, others, history_len=30)
    assert changed.dtype == np.float32 and changed.shape == windows.shape
    np.testing.assert_array_equal(changed[:, :30], windows[:, :30])  # what was observed stays
    first_step = changed[:, 30] - changed[:, 29]  # the other activity's motion from the observed pose on
    np.testing.assert_allclose(first_step, others[:, 30] - others[:, 29] - (windows[:, 29] - others[:, 29]) / BLEND_ROWS,
                               atol=1e-5)
    np.testing.assert_allclose(changed[:, 30 + BLEND_ROWS - 1:], others[:, 30 + BLEND_ROWS - 1:], atol=1e-6)
    quick = change_activity(windows, others, history_len=30, blend_rows=3)  # [augment] blend_rows
    np.testing.assert_allclose(quick[:, 32:], others[:, 32:], atol=1e-6)
    assert not np.allclose(quick[:, 31], others[:, 31])


def test_the_speed_loss_charges_a_forecast_that_slows_down_not_one_that_keeps_the_pace():
    from skelcast.model.nets.expmap import speed_loss

    rng = np.random.default_rng(4)
    last = torch.from_numpy(rng.normal(size=(8, 60)).astype(np.float32))
    target = last[:, None] + torch.cumsum(torch.from_numpy(rng.normal(0, 0.02, (8, 25, 60)).astype(np.float32)), 1)
    assert speed_loss(target, target, last).item() == 0.0
    slowed = last[:, None] + 0.3 * (target - last[:, None])  # the same path at 30 % of the pace
    held = last[:, None].expand_as(target)
    assert 0.5 < speed_loss(slowed, target, last).item() < speed_loss(held, target, last).item()
    config = load_train_config(CONFIGS / "mhu_full_offset.toml")
    assert config["loss"]["speed_weight"] == 0.0  # off unless a config asks


@pytest.mark.slow
def test_a_label_model_trains_on_changed_activities_with_their_labels(h36m_root, tmp_path):
    config = small_config(h36m_root, "mhu_full_velocity.toml")
    config["model"]["labels"] = True
    config["augment"]["activity_change"] = 1.0
    trainer = Trainer(config, tmp_path / "run")
    windows, picks = sample_windows(trainer.sequences, 35, 32, np.random.default_rng(5))
    changed, sequence_ids = trainer.changed_activities(windows, picks[:, 0])
    assert (trainer.actions[sequence_ids] != trainer.actions[picks[:, 0]]).all()  # every label now another's
    np.testing.assert_array_equal(changed[:, :config["data"]["history"]], windows[:, :config["data"]["history"]])
    assert not np.allclose(changed, windows)
    trainer.run(steps=2)
    config["model"]["labels"] = False
    with pytest.raises(ConfigError, match=r"\[augment\] activity_change is a share in \[0, 1\] of a label model"):
        Trainer(config, tmp_path / "other")
    config["model"]["labels"], config["augment"]["activity_change"] = True, 1.5
    with pytest.raises(ConfigError, match=r"activity_change is a share in \[0, 1\] .*, got 1.5"):
        Trainer(config, tmp_path / "third")
    config["augment"]["activity_change"], config["augment"]["blend_rows"] = 1.0, 0
    with pytest.raises(ConfigError, match=r"\[augment\] blend_rows is a number of rows, at least 1, got 0"):
        Trainer(config, tmp_path / "fourth")


def test_a_future_decoded_in_chunks_observes_its_own_output_as_transfer_does():
    from skelcast.model.nets.expmap import decode_in_chunks
    from skelcast.model.nets.mhu import MotionPredictor

    torch.manual_seed(6)
    predictor = MotionPredictor(12, 16, 16, 16, features="pose_velocity", num_labels=3).eval()
    history = torch.randn(2, 30, 12)
    label = torch.eye(3)[[0, 2]]
    with torch.no_grad():
        whole = decode_in_chunks(predictor, history, 25, 25, label)
        chunked = decode_in_chunks(predictor, history, 25, 10, label)
        np.testing.assert_array_equal(whole.numpy(), predictor(history, 25, label).numpy())
        first = predictor(history, 10, label)
        second = predictor(torch.cat([history, first], dim=1)[:, -30:], 10, label)
        third = predictor(torch.cat([history, first, second], dim=1)[:, -30:], 5, label)
    assert chunked.shape == (2, 25, 12)
    np.testing.assert_allclose(chunked.numpy(), torch.cat([first, second, third], dim=1).numpy(), atol=1e-6)
    assert not np.allclose(chunked.numpy(), whole.numpy(), atol=1e-3)  # fed back, the later rows change
    assert load_train_config(CONFIGS / "mhu_full_offset.toml")["data"]["future_chunk"] == 0  # off unless asked


@pytest.mark.slow
def test_an_expmap_run_starts_from_a_model_file_and_refuses_one_trained_otherwise(h36m_root, tmp_path):
    config = small_config(h36m_root, "mhu_full_velocity.toml")
    config["model"]["labels"] = True
    donor = Trainer(config, tmp_path / "donor")
    donor.run(steps=5)
    donor_file = tmp_path / "donor.onnx"
    export_onnx(donor.checkpoint_path, donor_file)
    started = Trainer({**config, "train": {**config["train"], "init_from": donor_file}}, tmp_path / "started")
    windows = np.stack([s[200:230] for s in started.sequences[:3]])
    labels = started.labels[:3]
    with torch.no_grad():
        got = started.forecaster.eval()(torch.from_numpy(windows), action=torch.from_numpy(labels)).numpy()
    np.testing.assert_allclose(got, OnnxForecaster(donor_file)(windows, action=labels), atol=1e-4)
    config["data"].update(future=50, future_chunk=25)  # and it trains on a longer future, fed back
    Trainer({**config, "train": {**config["train"], "init_from": donor_file}}, tmp_path / "longer").run(steps=2)

    other_scaling = {**config, "model": {**config["model"], "scaling": "minmax"},
                     "train": {**config["train"], "init_from": donor_file}}
    with pytest.raises(ModelFileError, match=r"forecasts up to .* rad away from the file's: .*\[model\] scaling"):
        Trainer(other_scaling, tmp_path / "refused")
    missing = {**config, "train": {**config["train"], "init_from": tmp_path / "none.onnx"}}
    with pytest.raises(ConfigError, match=r"\[train\] init_from: model file .*none.onnx does not exist"):
        Trainer(missing, tmp_path / "missing")
    config["data"]["future_chunk"] = -1
    with pytest.raises(ConfigError, match=r"\[data\] future_chunk is a number of rows .*got -1"):
        Trainer(config, tmp_path / "negative")


@pytest.mark.slow
def test_label_conditioned_model_trains_exports_evaluates_and_transfers(h36m_root, tmp_path, capsys, caplog):
    from skelcast.model.evaluation.evaluate import action_one_hot, evaluate
    from skelcast.node.cli import main

    config = small_config(h36m_root, "mhu_full_velocity.toml", learning_rate=0.003)
    config["model"]["labels"] = True
    trainer = Trainer(config, tmp_path / "run")
    assert trainer.labels.shape == (len(trainer.sequences), 15) and (trainer.labels.sum(axis=1) == 1).all()
    windows, picks = sample_windows(trainer.sequences, 40, 64, np.random.default_rng(99))
    fixed, labels = torch.from_numpy(windows), torch.from_numpy(trainer.labels[picks[:, 0]])
    with torch.no_grad():
        before = training_loss(trainer.forecaster, fixed, config, labels=labels).item()
    trainer.run(steps=30)
    with torch.no_grad():
        after = training_loss(trainer.forecaster, fixed, config, labels=labels).item()
    assert after < 0.9 * before, (before, after)

    out = tmp_path / "label.onnx"
    assert main(["export", "--checkpoint", str(trainer.checkpoint_path), "--out", str(out),
                 "--h36m-root", str(h36m_root)]) == 0
    model = OnnxForecaster(out)
    assert [i.name for i in model.session.get_inputs()] == ["history", "action"]
    assert json.loads(model.metadata["action_order"])[0] == "walking"
    assert len(json.loads(model.metadata["validation"])["mean"]["model"]) == 8  # measured with the true labels
    history = windows[:4, :30]
    action = action_one_hot("sitting", 4)
    with torch.no_grad():
        expected = trainer.forecaster(torch.from_numpy(history), 25, torch.from_numpy(action)).numpy()
    np.testing.assert_allclose(model(history, action=action), expected, atol=1e-4)
    assert not np.allclose(model(history, action=action_one_hot("walking", 4)), expected, atol=1e-4)
    result = evaluate(model, h36m_root, 11, actions=("walking",), labelled=True)
    assert len(result["mean"]["model"]) == 8

    gif = tmp_path / "transfer.gif"
    clip = next((h36m_root / "S11").glob("walking_1.txt*"))
    assert main(["transfer", "--clip", str(clip), "--to", "sitting", "--seconds", "2", "--model", str(out),
                 "--out", str(gif), "--against", "walking", "--h36m-root", str(h36m_root)]) == 0
    printed = capsys.readouterr().out
    compared = re.search(r"subject 11's sitting clips: mean joint speed (\S+) m/s \(generated / that: (\S+)\); nearest "
                         r"real segment: sitting (\S+) m, walking (\S+) m", printed)
    assert compared and all(float(v) > 0 for v in compared.groups()), printed
    assert "80 frames (50 generated)" in printed
    assert re.search(r"mean joint speed: observed 0\.\d{3} m/s, generated \d\.\d{3} m/s", printed)
    apart = re.search(r"from the walking generation: 0.4 s (\S+) m, 1 s (\S+) m, 2 s (\S+) m$", printed, re.MULTILINE)
    assert apart and all(float(d) > 0 for d in apart.groups()), printed
    assert main(["transfer", "--clip", str(clip), "--to", "sitting", "--seconds", "1", "--model", str(out),
                 "--out", str(tmp_path / "same.png"), "--against", "sitting"]) == 0
    assert "from the sitting generation: 0.4 s 0.000 m, 1 s 0.000 m" in capsys.readouterr().out
    refused = tmp_path / "refused.gif"  # a new file: gif exists, and would be refused for that first
    assert main(["transfer", "--clip", str(clip), "--to", "dancing", "--model", str(out), "--out", str(refused)]) == 2
    assert main(["transfer", "--clip", str(clip), "--to", "sitting", "--against", "dancing", "--model", str(out),
                 "--out", str(refused)]) == 2
    assert "--against: " in caplog.text


@pytest.mark.slow
def test_a_non_finite_batch_is_skipped_and_logged_and_a_diverged_run_stops(h36m_root, tmp_path, caplog):
    trainer = Trainer(small_config(h36m_root), tmp_path / "run")
    honest = trainer.batch_loss
    bad_steps = {3}
    trainer.batch_loss = lambda *a: honest(*a) * (math.inf if trainer.step + 1 in bad_steps else 1.0)
    trainer.run(steps=2)
    before = copy.deepcopy(trainer.forecaster.state_dict())
    trainer.run(steps=3)  # the step-3 batch: no update
    after = trainer.forecaster.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert trainer.step == 3 and trainer.skipped_updates == 1 and "update skipped (1 so far)" in caplog.text
    trainer.run(steps=5)
    assert trainer.skipped_updates == 1 and json.loads(
        (tmp_path / "run/metrics.jsonl").read_text().splitlines()[-1])["step"] == 5
    bad_steps.update(range(6, 40))
    with pytest.raises(FloatingPointError, match="not finite for 10 steps in a row"):
        trainer.run(steps=40)


@pytest.mark.slow
def test_resume_drops_log_lines_written_after_the_checkpoint(h36m_root, tmp_path):
    config = small_config(h36m_root)
    Trainer(copy.deepcopy(config), tmp_path / "run").run(steps=4)
    log_path = tmp_path / "run/metrics.jsonl"
    with log_path.open("a") as log_file:  # what a session stopped between checkpoints leaves behind
        log_file.write(json.dumps({"step": 7, "loss": 0.5}) + "\n")
    resumed = Trainer(copy.deepcopy(config), tmp_path / "run")
    resumed.resume()
    steps = [json.loads(line)["step"] for line in log_path.read_text().splitlines()]
    assert resumed.step == 4 and steps and max(steps) == 4


@pytest.mark.slow
def test_weight_average_is_validated_exported_and_resumed_exactly(h36m_root, tmp_path, straight_and_resumed):
    config = small_config(h36m_root, average_decay=0.9)
    straight, second = straight_and_resumed(Trainer, config, stop=6, total=12)
    assert losses(tmp_path / "resumed") == losses(tmp_path / "straight")
    for a, b in [(straight.forecaster, second.forecaster), (straight.evaluated, second.evaluated)]:
        for x, y in zip(a.state_dict().values(), b.state_dict().values()):
            torch.testing.assert_close(x, y, rtol=0, atol=0)

    name = "predictor.embedding.first.weight"
    before = straight.evaluated.state_dict()[name].clone()
    straight.train_step()
    trained, averaged = straight.forecaster.state_dict()[name], straight.evaluated.state_dict()[name]
    torch.testing.assert_close(averaged, 0.9 * before + 0.1 * trained)
    assert not torch.equal(averaged, trained)

    exported, _ = load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")  # what evaluate and export use
    for x, y in zip(exported.state_dict().values(), second.evaluated.state_dict().values()):
        torch.testing.assert_close(x, y, rtol=0, atol=0)

    config["train"]["average_decay"] = 1.0
    with pytest.raises(ConfigError, match=r"\[train\] average_decay must be in \[0, 1\), got 1.0"):
        Trainer(config, tmp_path / "bad")


def test_shipped_expmap_model_reproduces_its_results_and_beats_zero_velocity_by_the_papers_margins(h36m_root):
    model = OnnxForecaster(SHIPPED)
    result = evaluate(model, h36m_root, 11)
    recorded = json.loads((ROOT / "docs" / "results" / "mhu_h36m_s11.json").read_text())
    for action, errors in recorded["actions"].items():
        np.testing.assert_allclose(result["actions"][action]["model"], errors["model"], atol=1e-5)
    at_export = json.loads(model.metadata["validation"])  # measured through torch before the export
    np.testing.assert_allclose(result["mean"]["model"], at_export["mean"]["model"], atol=1e-4)
    for ms, error, zero in zip(result["horizons_ms"], result["mean"]["model"], result["mean"]["zero_velocity"]):
        assert error < zero and (zero - error) / zero >= PAPER_MARGINS.get(ms, 0.0), (ms, error, zero)
    shipped_config = json.loads(model.metadata["training_config"])
    config = json.loads(json.dumps(load_train_config(CONFIGS / "mhu_full_offset.toml"), default=str))
    shipped_config["data"]["h36m_root"] = config["data"]["h36m_root"]  # the exporting machine's path
    assert with_defaults(shipped_config, TRAIN_SCHEMA) == config  # `skelcast train --config model/configs/mhu_full_offset.toml` retrains it
    assert model.metadata["history"] == "30" and model.metadata["horizon"] == "25"


@pytest.mark.slow
def test_shipped_transfer_model_reproduces_its_results_and_is_retrained_by_its_config(h36m_root):
    model = OnnxForecaster(ROOT / "model" / "weights" / "mhu_h36m_transfer.onnx")
    result = evaluate(model, h36m_root, 11, labelled=True)
    recorded = json.loads((ROOT / "docs" / "results" / "mhu_h36m_transfer_s11.json").read_text())
    np.testing.assert_allclose(result["mean"]["model"], recorded["mean"]["model"], atol=1e-5)
    shipped_config = json.loads(model.metadata["training_config"])
    config = json.loads(json.dumps(load_train_config(CONFIGS / "mhu_label_transfer.toml"), default=str))
    for section, key in (("data", "h36m_root"), ("train", "init_from"), ("train", "threads")):  # the machine's
        shipped_config[section][key] = config[section][key]
    assert config["train"]["init_from"].endswith("mhu_h36m_label.onnx")
    shipped_config["train"]["steps"] = int(model.metadata["training_steps"])  # a run taken on with --resume --steps
    assert with_defaults(shipped_config, TRAIN_SCHEMA) == config
    assert model.metadata["training_steps"] == "1100"


@pytest.mark.slow
def test_the_label_model_reproduces_its_results_and_its_label_changes_the_forecast(h36m_root, history_model):
    from skelcast.model.data.mocap import load_h36m
    from skelcast.model.evaluation.evaluate import action_one_hot

    model = OnnxForecaster(history_model("mhu_h36m_label.onnx", "d204261"))
    result = evaluate(model, h36m_root, 11, labelled=True)
    recorded = json.loads((ROOT / "docs" / "results" / "mhu_h36m_label_s11.json").read_text())
    for action, errors in recorded["actions"].items():
        np.testing.assert_allclose(result["actions"][action]["model"], errors["model"], atol=1e-5)
    assert json.loads(model.metadata["training_config"])["model"]["labels"] is True
    history = load_h36m(next((h36m_root / "S11").glob("walking_1.txt*")))[None, 100:130]
    walking, sitting = (model(history, action=action_one_hot(a, 1)) for a in ("walking", "sitting"))
    assert np.abs(walking - sitting).max() > 0.01  # radians of some joint within the second


def test_real_windows_replace_their_share_of_a_batch_with_the_recorded_future_as_truth():
    rng = np.random.default_rng(0)
    observed, clean = np.zeros((10, 40, 17, 3)), np.zeros((10, 40, 17, 3))
    real = rng.normal(size=(50, 40, 17, 3))
    mixed_observed, mixed_clean = mix_real(observed, clean, real, 0.4, 30, rng, 0.0, 8)
    assert not mixed_observed[4:].any() and not mixed_clean[4:].any()  # the mocap part untouched
    np.testing.assert_array_equal(mixed_observed[:4, 30:], mixed_clean[:4, 30:])  # the recorded future
    np.testing.assert_array_equal(mixed_observed[:4, :29], mixed_clean[:4, :29])
    np.testing.assert_allclose(mixed_clean[:4, 29], mixed_observed[:4, 28:31].mean(axis=1))
    assert not observed.any()  # the caller's batch is not written to


def test_turned_real_windows_keep_their_pelvis_bones_and_height_and_mirrored_ones_swap_their_sides():
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(20, 40, 17, 3))
    windows[3, 5, 2] = np.nan  # an unseen joint stays unseen
    turned = turn_and_mirror(windows, 30, rng, 180.0, 0.0)
    np.testing.assert_allclose(turned[:, 29, 0], windows[:, 29, 0], atol=1e-5)  # about the last observed pelvis
    np.testing.assert_allclose(turned[..., 2], windows[..., 2], atol=1e-5)  # about the vertical
    centre = windows[:, 29:30, :1]
    np.testing.assert_allclose(np.linalg.norm(turned - centre, axis=-1), np.linalg.norm(windows - centre, axis=-1),
                               atol=1e-5)  # rigid
    assert np.isnan(turned[3, 5, 2]).all() and np.isfinite(turned).sum() == np.isfinite(windows).sum()
    assert np.abs(turned[..., :2] - windows[..., :2])[np.isfinite(windows[..., :2])].max() > 0.5  # turned indeed
    mirrored = turn_and_mirror(windows, 30, rng, 0.0, 1.0)
    expected = windows[:, :, list(MIRRORED_JOINTS)]
    expected[..., 1] = 2 * windows[:, 29:30, :1, 1] - expected[..., 1]
    np.testing.assert_allclose(mirrored, expected, atol=1e-5)
    _, mixed = mix_real(np.zeros((10, 40, 17, 3)), np.zeros((10, 40, 17, 3)), windows[:, :40], 1.0, 30, rng, 0.0, 8,
                        turn_deg=90.0, mirror_prob=0.5)
    assert not any(np.allclose(m[30:], w[30:], equal_nan=True) for m in mixed for w in windows)


def test_a_turn_or_a_mirror_outside_its_range_is_refused():
    from skelcast.model.training.train_config import check_augmentation

    good = {"missing_prob": 0.1, "camera_prob": 0.5, "short_history_prob": 0.2, "clean_prob": 0.2, "still_prob": 0.1,
            "min_history": 8, "real_turn_deg": 0.0, "real_mirror_prob": 0.0}
    check_augmentation(good, 30)
    with pytest.raises(ConfigError, match="real_turn_deg"):
        check_augmentation(good | {"real_turn_deg": 270.0}, 30)
    with pytest.raises(ConfigError, match="real_mirror_prob"):
        check_augmentation(good | {"real_mirror_prob": 1.5}, 30)


def test_a_real_share_without_real_recordings_is_refused(tmp_path):
    from skelcast.model.training.train import real_training_windows
    assert real_training_windows("", 0.0) == (None, {})
    with pytest.raises(ConfigError, match="real_root"):
        real_training_windows(tmp_path / "absent", 0.5)
    with pytest.raises(ConfigError, match="real_share"):
        real_training_windows(tmp_path, 1.5)


@pytest.mark.slow
def test_real_validation_subjects_leave_the_training_windows_and_the_test_split_stays_out(real_root, monkeypatch):
    from skelcast.model.data.real import load_real
    from skelcast.model.data.real_splits import split_tracks, windows_of
    from skelcast.model.training import train
    from skelcast.model.training.train import real_training_windows

    tracks = load_real(real_root, ("precog", "sbu"))  # two folders, read once: the split is per folder
    monkeypatch.setattr(train, "load_real", lambda root: tracks)
    everything, none = real_training_windows(real_root, 0.5)
    training, validation = real_training_windows(real_root, 0.5, ["precog-6", "sbu-6"])
    assert none == {} and set(validation) == {"precog", "sbu"}
    held = sum(len(w) for w in validation.values())
    assert 0 < len(training) < len(everything) and held > 0
    test = np.concatenate([w for w in windows_of(split_tracks(tracks, "test")).values() if len(w)])
    seen = {w.tobytes() for w in np.concatenate([training, *validation.values()])[:, 0]}
    assert not any(w.tobytes() in seen for w in test[:, 0])
    with pytest.raises(ConfigError, match="precog-7"):  # a test subject is no validation subject
        real_training_windows(real_root, 0.5, ["precog-7"])


def test_still_windows_hold_their_last_observed_pose_throughout():
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(200, 40, 17, 3))
    observed, clean = augment(windows, 30, rng, 0.0, 0.0, (1.0, 1.0), still_prob=0.5)
    still = np.all(np.isclose(clean, clean[:, 29:30]), axis=(1, 2, 3))
    assert 70 < still.sum() < 130  # about half, and the rest keep their motion
    np.testing.assert_allclose(clean[still], np.broadcast_to(windows[still, 29:30], clean[still].shape))
    np.testing.assert_array_equal(observed, clean)  # no noise asked for: the input is the truth
    real = rng.normal(size=(50, 40, 17, 3))
    mixed_observed, mixed_clean = mix_real(np.zeros((100, 40, 17, 3)), np.zeros((100, 40, 17, 3)), real, 1.0, 30,
                                           rng, 0.0, 8, still_prob=0.5)
    held = np.all(mixed_observed == mixed_observed[:, 29:30], axis=(1, 2, 3))
    assert 30 < held.sum() < 70
    np.testing.assert_allclose(mixed_clean[held], mixed_observed[held])  # a held pose is its own truth
    moving = ~held
    np.testing.assert_allclose(mixed_clean[moving, 29], mixed_observed[moving, 28:31].mean(axis=1))
