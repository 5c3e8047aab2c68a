"""node/cli/: the `skelcast` command and its subcommands."""

import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.model.data.recording import load_frames, read_metadata, read_recording
from skelcast.node.cli import main

REPO = Path(__file__).resolve().parents[2]
SUBCOMMANDS = ["run", "record", "config",  # listed by room, in node/cli/__init__.py GROUPS order
               "info", "make-demo", "datasets",
               "devices", "serial-send",
               "echo", "hz", "separation", "view", "ros2",
               "bench", "real-check", "dropout-check", "separation-check", "safety-check", "ros2-bench",
               "train", "export", "quantize", "lean", "fit-radius", "fit-safety",
               "evaluate", "report", "render", "transfer", "baseline"]


def error_messages(caplog):
    return [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR and r.name == "skelcast"]


def assert_demo_summary(out, frame_count):
    # The installed package may hold its own copy of the clip: match the file, not the folder.
    assert re.search(rf"^recording  \S*/{DEMO_CLIP.name}$", out, re.MULTILINE)
    assert re.search(rf"^frames     {frame_count} from 1 source\(s\), tracks \[0\]$", out, re.MULTILINE)
    assert re.search(r"^duration   \d+\.\d\d s, mean rate 25\.00 Hz per track$", out, re.MULTILINE)
    assert "  licence: CMU mocap" in out


def test_info_summarises_the_demo_clip(capsys, demo_frames):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert 900 <= len(demo_frames) <= 1000
    assert_demo_summary(out, len(demo_frames))
    assert "missing joints 0" in out


@pytest.mark.parametrize("name", ["walking_1.txt", "walking_1.txt.gz"])
def test_info_summarises_a_mocap_text_file_as_run_and_render_read_it(tmp_path, capsys, private_cache, name):
    import gzip

    rows = "\n".join(",".join(["0.0"] * 99) for _ in range(50)) + "\n"  # 1 s of Human3.6M rows at 50 Hz: a rest pose
    path = tmp_path / name
    path.write_bytes(gzip.compress(rows.encode()) if name.endswith(".gz") else rows.encode())
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"recording  {path}\nframes     25 from 1 source(s), tracks [0]\n")
    assert "duration   0.96 s, mean rate 25.00 Hz per track" in out and "missing joints 0" in out


@pytest.mark.parametrize("content", [None, b"not an mcap file at all, just text\n" * 10],
                         ids=["missing", "garbage"])
def test_info_on_a_bad_file_logs_the_file_and_returns_2(tmp_path, capsys, caplog, content):
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    assert main(["info", str(path)]) == 2
    assert capsys.readouterr().out == ""
    [message] = error_messages(caplog)
    assert str(path) in message


def test_config_prints_the_resolved_values(capsys):
    assert main(["config", "--config", str(REPO / "config.toml")]) == 0
    out = capsys.readouterr().out
    cmu_root = (REPO / "../shared/data/cmu/train").resolve()
    assert out.splitlines()[0] == "[data]"
    assert f"cmu_root = {str(cmu_root)!r}" in out.splitlines()


@pytest.mark.parametrize("text, fragment", [
    ('[data]\nh36m_root = "h36m"\ncmu_root = 3\nreal_root = "real"\n', "[data] cmu_root must be a path string"),
    ('[data]\nh36m_root = "h36m"\n', "missing key [data] cmu_root"),
    ('[data]\nh36m_root = "h36m"\ncmu_root = "cmu"\nspeed = 1\n', "unknown key [data] speed"),
])
def test_config_with_a_bad_key_logs_it_and_returns_2(tmp_path, capsys, caplog, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["config", "--config", str(path)]) == 2
    assert capsys.readouterr().out == ""
    [message] = error_messages(caplog)
    assert str(path) in message and fragment in message


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_subcommand_help_exits_0_with_usage(capsys, command):
    with pytest.raises(SystemExit) as caught:
        main([command, "--help"])
    assert caught.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: skelcast {command}")


def test_top_level_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as caught:
        main(["--help"])
    assert caught.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: skelcast")
    listed = re.findall(r"^    (\S+)\s", out, re.MULTILINE)
    assert listed == SUBCOMMANDS


@pytest.mark.parametrize("argv", [[], ["frobnicate"], ["info", "a.mcap", "b.mcap"]],
                         ids=["no-command", "unknown-command", "extra-argument"])
def test_bad_usage_exits_2(capsys, argv):
    with pytest.raises(SystemExit) as caught:
        main(argv)
    assert caught.value.code == 2
    assert "usage: skelcast" in capsys.readouterr().err


def make_demo_argv(how, cmu_root, shipped_config):
    """make-demo arguments giving the CMU folder on the command line or through a config file."""
    if how == "cmu-root":
        return ["--cmu-root", str(cmu_root)]
    config = shipped_config({"data.h36m_root": "h36m", "data.cmu_root": cmu_root})
    return ["--config", str(config)]


@pytest.mark.parametrize("how", ["cmu-root", "config"])
def test_make_demo_writes_a_readable_clip(cmu_root, tmp_path, capsys, demo_frames, how, shipped_config):
    out = tmp_path / "demo.mcap"
    assert main(["make-demo", *make_demo_argv(how, cmu_root, shipped_config), "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"wrote {out}: {len(demo_frames)} frames")
    frames = list(read_recording(out))
    assert len(frames) == len(demo_frames)
    np.testing.assert_array_equal(frames[-1].positions, demo_frames[-1].positions)
    assert "CMU" in read_metadata(out)["origin"]


def test_make_demo_without_the_data_returns_2_and_writes_nothing(tmp_path, caplog):
    out = tmp_path / "demo.mcap"
    assert main(["make-demo", "--cmu-root", str(tmp_path / "no-cmu"), "--out", str(out)]) == 2
    [message] = error_messages(caplog)
    assert str(tmp_path / "no-cmu") in message
    assert not out.exists()


def test_datasets_with_a_missing_human36m_root_returns_2(tmp_path, caplog, shipped_config):
    config = shipped_config({"data.h36m_root": "no-h36m", "data.cmu_root": "no-cmu"})
    assert main(["datasets", "--config", str(config)]) == 2
    [message] = error_messages(caplog)
    assert f"Human3.6M root not found: {tmp_path / 'no-h36m'}" in message


def test_console_entry_point_runs_info_from_any_directory(demo_frames, skelcast):
    result = skelcast.run("info")
    assert result.returncode == 0, result.stderr
    assert_demo_summary(result.stdout, len(demo_frames))


def test_console_entry_point_exits_2_on_a_bad_file(tmp_path, skelcast):
    path = tmp_path / "bad.mcap"
    path.write_bytes(b"x" * 100)
    result = skelcast.run("info", path)
    assert result.returncode == 2
    assert "ERROR skelcast" in result.stderr and str(path) in result.stderr


def fake_result(model, zero, metric="euler"):
    per_action = {"model": model, "zero_velocity": zero}
    return {"subject": 11, "metric": metric, "units": "rad", "num_windows": 8, "horizons_ms": [80, 160],
            "actions": {"walking": per_action}, "mean": per_action, "skipped": []}


def test_report_renders_markdown_and_marks_wins(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(fake_result([0.25, 0.6], [0.3, 0.5])))
    b.write_text(json.dumps(fake_result([0.35, 0.4], [0.3, 0.5])))
    assert main(["report", f"full={a}", f"mse={b}", "--actions", "walking"]) == 0
    out = capsys.readouterr().out
    assert "| zero-velocity | 0.300 | 0.500 |" in out
    assert "| full | **0.250** | 0.600 |" in out and "| mse | 0.350 | **0.400** |" in out
    assert out.count("| 80 ms | 160 ms |") == 2  # the mean and walking


def test_report_refuses_results_of_different_evaluations(tmp_path, caplog):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(fake_result([0.25, 0.6], [0.3, 0.5])))
    b.write_text(json.dumps(fake_result([0.25, 0.6], [0.3, 0.5], metric="mpjpe")))
    assert main(["report", f"a={a}", f"b={b}"]) == 2
    assert "different evaluations" in " ".join(error_messages(caplog))


def test_safety_check_names_what_it_cannot_replay_and_separation_check_keeps_its_clips(tmp_path, caplog):
    model = str(REPO / "model" / "weights" / "constant_velocity_xyz.onnx")
    for args, expected in ((["--model", model], "give --clips, --real or both"),
                           (["--model", model, "--real", str(tmp_path / "absent")], "is not a folder of real recordings"),
                           (["--model", model, "--clips", str(DEMO_CLIP), "--drop-prob", "1.5"], "--drop-prob must be in"),
                           (["--model", model, "--clips", str(DEMO_CLIP), "--camera", "-1"], "--camera must be in")):
        caplog.clear()
        assert main(["safety-check", *args]) == 2
        assert expected in " ".join(error_messages(caplog))
    with pytest.raises(SystemExit) as caught:  # argparse: --clips is required, --real is no option of it
        main(["separation-check", "--model", model, "--robot", "1", "0", "1", "--real", str(tmp_path)])
    assert caught.value.code == 2


def test_train_refuses_to_overwrite_or_resume_nothing(tmp_path, caplog):
    run = tmp_path / "run"
    assert main(["train", "--config", "model/configs/mhu_full.toml", "--run-dir", str(run), "--resume"]) == 2
    assert "nothing to resume" in " ".join(error_messages(caplog))


def test_evaluate_reports_a_missing_or_corrupt_model(tmp_path, caplog):
    garbage = tmp_path / "model.onnx"
    garbage.write_bytes(b"not a model")
    assert main(["evaluate", "--model", str(tmp_path / "absent.onnx")]) == 2
    assert main(["evaluate", "--model", str(garbage)]) == 2
    messages = " ".join(error_messages(caplog))
    assert "model file not found" in messages and "not a loadable ONNX model" in messages


def test_run_refuses_a_corrupt_or_wrong_model_and_a_bad_config(tmp_path, caplog, shipped_config):
    garbage = tmp_path / "model.onnx"
    garbage.write_bytes(b"\x00" * 100)
    assert main(["run", "--config", str(shipped_config({"model.path": garbage}))]) == 2
    assert main(["run", "--config", str(shipped_config(add={"node.speed": 2}))]) == 2
    messages = " ".join(error_messages(caplog))
    assert f"{garbage}: not a loadable ONNX model" in messages and "unknown key [node] speed" in messages


@pytest.mark.parametrize("edits, fragment", [
    ({"driver.rate": -1.0}, "[driver] rate must be 0.0 to 100.0, got -1.0"),
    ({"driver.sensor_rpy_deg": [0.0, 0.0]}, "[driver] sensor_rpy_deg must have 3 items, got 2"),
    ({"driver.sensor_xyz_m": [0.0, 0.0, 0.0, 0.0]}, "[driver] sensor_xyz_m must have 3 items, got 4"),
    ({"node.lost_after_s": 0.1}, "[node] lost_after_s (0.1) must be above [node] coast_after_s (0.2)"),
])
def test_run_refuses_an_impossible_setting_with_status_2_before_publishing(caplog, shipped_config, edits, fragment):
    assert main(["run", "--config", str(shipped_config(edits))]) == 2
    [message] = error_messages(caplog)
    assert fragment in message and "publishing" not in caplog.text


def test_run_refuses_a_model_of_another_horizon_than_its_metadata_before_publishing(tmp_path, caplog, shipped_config):
    import onnx

    model = onnx.load(str(REPO / "model/weights/constant_velocity_xyz.onnx"))  # forecasts 10 steps
    for entry in model.metadata_props:
        entry.value = {"horizon": "5", "radius_m": json.dumps([[0.1] * 17] * 5)}.get(entry.key, entry.value)
    path = tmp_path / "five.onnx"
    onnx.save(model, str(path))
    assert main(["run", "--config", str(shipped_config({"model.path": path}))]) == 2
    [message] = error_messages(caplog)
    assert message == f"{path}: output forecast came out (1, 10, 17, 3), expected (1, 5, 17, 3): windows, the " \
                      "metadata's horizon 5, joints, xyz"
    assert "publishing" not in caplog.text


@pytest.mark.slow
def test_quantize_writes_an_int8_model_the_node_takes_and_never_overwrites(tmp_path, capsys, caplog):
    model = REPO / "model" / "weights" / "mhu_xyz_adaptive_real_lean.onnx"
    out = tmp_path / "int8.onnx"
    assert main(["quantize", "--model", str(model), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out and out.stat().st_size < model.stat().st_size / 2
    from skelcast.node.forecaster import PositionsForecaster

    fp32, int8 = PositionsForecaster(model), PositionsForecaster(out)
    assert int8.model.metadata["precision"].startswith("int8 weights") and int8.window_radius is not None
    windows = np.stack([f.positions for f in load_frames(DEMO_CLIP)[:30]])[None]
    change = np.abs(int8(windows) - fp32(windows))  # metres: changed, and only a little
    # The forecast errs by 11-58 mm on S11; int8 moves this window's by 17 mm on average, 0.19 m at most.
    assert 0 < change.mean() < 0.03 and change.max() < 0.3
    assert main(["quantize", "--model", str(model), "--out", str(out)]) == 2
    assert f"{out} exists" in caplog.text


@pytest.mark.slow
def test_quantize_reaches_into_the_branches_of_a_lean_model_and_writes_fp16(tmp_path):
    from skelcast.model.training.onnx_files import batch_dependence, lean_check_windows
    from skelcast.node.forecaster import PositionsForecaster

    model = REPO / "model" / "weights" / "mhu_xyz_adaptive_real_lean.onnx"  # weights used inside ONNX If branches
    windows = lean_check_windows(np.random.default_rng(0))
    fp32 = PositionsForecaster(model)(windows)
    for precision in ("int8", "fp16"):
        out = tmp_path / f"{precision}.onnx"
        assert main(["quantize", "--model", str(model), "--out", str(out), "--to", precision]) == 0
        lowered = PositionsForecaster(out)
        assert lowered.model.metadata["precision"].startswith({"int8": "int8", "fp16": "float16"}[precision])
        change = np.abs(lowered(windows) - fp32)
        # Changed (a skipped branch would leave it at 0), a little: int8 by 21 mm on average, fp16 by 3 mm.
        assert 0 < change.mean() < {"int8": 0.03, "fp16": 0.01}[precision], precision
    assert batch_dependence(model) < 1e-5  # float32: the same forecast alone or in a batch, up to rounding
    assert batch_dependence(tmp_path / "int8.onnx") > 0.01  # activations quantised with one scale per batch


def test_the_bench_crowd_of_64_stays_inside_the_workspace():
    from skelcast.node.checks.bench import crowd_frames
    from skelcast.node.config import packaged_config
    from skelcast.node.plausibility import Plausibility

    plausibility = Plausibility(packaged_config().node)
    for batch in crowd_frames(64, 5):
        assert not plausibility.outside_workspace(np.stack([f.positions for f in batch]), range(64)).any()


def test_the_bench_camera_crowd_is_noisy_and_holed_and_seeded_per_person():
    from skelcast.node.checks.bench import crowd_frames

    clean, camera = crowd_frames(2, 40), crowd_frames(2, 40, camera_noise=0.02)
    seen = np.stack([[f.positions for f in batch] for batch in camera])  # (ticks, tracks, 17, 3)
    truth = np.stack([[f.positions for f in batch] for batch in clean])
    assert np.isnan(seen).any() and 0.005 < np.nanmean(np.abs(seen - truth)) < 0.2
    assert not np.allclose(np.nan_to_num(seen[:, 0] - truth[:, 0]), np.nan_to_num(seen[:, 1] - truth[:, 1]))


def test_bench_names_a_camera_noise_out_of_range(caplog):
    assert main(["bench", "--tracks", "1", "--ticks", "5", "--camera", "-0.1"]) == 2
    assert "--camera must be in [0, 0.2], got -0.1" in caplog.text


@pytest.mark.slow
def test_bench_prints_both_ways_for_each_track_count(capsys):
    assert main(["bench", "--tracks", "1", "3", "--ticks", "15"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "GFLOP/s" in lines[1] and "GB/s" in lines[1]  # the core's measured rates, for the bound
    rows = [line.split() for line in lines[3:-1]]
    assert [(r[0], r[1]) for r in rows] == [("1", "node"), ("1", "naive"), ("3", "node"), ("3", "naive")]
    assert all(float(r[2].rstrip("ms")) > 0 for r in rows) and len(rows[1]) == 11  # the naive rows carry a ratio
    for node_row in rows[::2]:  # memory per track, and the default (lean) model's bound with the ratio to it
        assert float(node_row[7]) > 0 and float(node_row[8].rstrip("ms")) > 0 and float(node_row[9]) > 1
    kernels = re.fullmatch(r"one call runs (\d+) onnxruntime kernels: at 1 track\(s\) the model p50 is (\S+) us "
                           r"per kernel", lines[-1])
    assert kernels and int(kernels[1]) > 100 and float(kernels[2]) > 0, lines[-1]


def test_run_names_a_bad_udp_target(caplog, shipped_config):
    config = shipped_config({"publish.udp_targets": ["no-port-here"]})
    assert main(["run", "--config", str(config)]) == 2
    assert "udp_targets entry 'no-port-here' is not host:port" in " ".join(error_messages(caplog))


@pytest.mark.slow
def test_run_from_any_directory_uses_the_packaged_config_model_and_clip(free_endpoint, skelcast):
    """No ./config.toml: the installed package's config, model and demo clip (CI installs non-editable)."""
    from skelcast.node.transport import Subscriber

    printed = skelcast.run("run", "--print-config", check=True).stdout
    paths = dict(re.findall(r"^(recording|path) = '(.+)'$", printed, re.MULTILINE))
    assert paths["recording"].endswith("cmu_walking.mcap") and paths["path"].endswith(".onnx")
    assert all(Path(p).is_file() for p in paths.values())
    process = skelcast.start("run", "--endpoint", free_endpoint)
    subscriber = Subscriber(free_endpoint, "forecast")
    try:
        kind, body = subscriber.receive(timeout_s=15)
        assert kind == "forecast" and body["people"][0]["forecast"].shape[1:] == (17, 3)
        assert skelcast.stop(process) == 0, skelcast.output(process)
    finally:
        subscriber.close()


def test_record_writes_the_drivers_frames_and_never_overwrites(tmp_path, demo_frames, caplog, shipped_config):
    config = shipped_config({"driver.rate": 0.0, "driver.loop": False})
    out = tmp_path / "capture.mcap"
    assert main(["record", "--config", str(config), "--out", str(out)]) == 0
    recorded = list(read_recording(out))
    assert len(recorded) == len(demo_frames)
    np.testing.assert_array_equal(recorded[100].positions, demo_frames[100].positions)  # identity transform
    assert read_metadata(out)["origin"].startswith("skelcast record")
    assert main(["record", "--config", str(config), "--out", str(out)]) == 2
    assert "never overwritten" in caplog.text


def test_report_renders_positions_results_with_both_baselines(tmp_path, capsys):
    scores = {"model": [10.0, 50.0], "zero_velocity": [20.0, 100.0], "constant_velocity": [5.0, 80.0]}
    per_action = {"world": scores, "root_relative": scores}
    result = {"subject": 11, "metric": "positions", "units": "mm", "num_windows": 256, "noise_m": 0.0,
              "horizons_ms": [80, 400], "actions": {"walking": per_action}, "mean": per_action, "skipped": []}
    path = tmp_path / "p.json"
    path.write_text(json.dumps(result))
    assert main(["report", f"MHU={path}", "--actions", "walking"]) == 0
    out = capsys.readouterr().out
    assert "| constant-velocity | 5.0 | 80.0 | |" in out
    assert "| MHU | 10.0 | **50.0** | 0.50 / 0.50 |" in out  # bold only where both baselines are beaten
    assert out.count("root_relative,") == 2


def test_positions_evaluate_refuses_a_model_without_the_positions_contract(tmp_path, caplog):
    import onnx
    from onnx import TensorProto, helper

    expmap_like = tmp_path / "expmap.onnx"
    graph = helper.make_graph(
        [helper.make_node("Identity", ["history"], ["forecast"])], "g",
        [helper.make_tensor_value_info("history", TensorProto.FLOAT, ["N", 30, 99])],
        [helper.make_tensor_value_info("forecast", TensorProto.FLOAT, ["N", 30, 99])])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(expmap_like))
    assert main(["evaluate", "--metric", "positions", "--model", str(expmap_like)]) == 2
    assert main(["evaluate", "--metric", "positions", "--noise-m", "-0.01"]) == 2
    messages = " ".join(error_messages(caplog))
    assert f"{expmap_like}: metadata lacks 'representation'" in messages and "--noise-m must be >= 0" in messages


def test_serial_config_and_port_errors_are_named(tmp_path, caplog, capsys, shipped_config):
    config = shipped_config({"driver.serial_joint_map": [0, 1, 2]})
    assert main(["run", "--config", str(config), "--driver", "serial"]) == 2
    assert main(["serial-send", "--port", str(tmp_path / "no-such-port")]) == 2
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "--driver", "camera"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'camera' (choose from 'replay', 'serial', 'depthai')" in capsys.readouterr().err
    messages = " ".join(error_messages(caplog))
    assert "[driver] serial_joint_map must have 17 items, got 3" in messages
    assert f"cannot open {tmp_path / 'no-such-port'}" in messages


def test_info_and_run_refuse_a_corrupt_demo_clip_naming_the_file(tmp_path, capsys, caplog, shipped_config):
    corrupt = tmp_path / "corrupt.mcap"
    data = bytearray(DEMO_CLIP.read_bytes())
    data[50_000:50_200] = bytes(b ^ 0xFF for b in data[50_000:50_200])  # 200 bytes inverted
    corrupt.write_bytes(bytes(data))
    assert main(["info", str(corrupt)]) == 2
    assert capsys.readouterr().out == ""
    assert main(["run", "--config", str(shipped_config({"driver.recording": str(corrupt)}))]) == 2
    messages = error_messages(caplog)
    assert len(messages) == 2 and all(m.startswith(f"{corrupt}: not a readable MCAP recording (CRCValidationError")
                                      for m in messages), messages


@pytest.mark.parametrize("failure", ["endpoint-taken", "serial-port-typo"])
def test_a_failed_start_leaves_no_recording_to_block_the_next(tmp_path, caplog, shipped_config, free_endpoint,
                                                               failure):
    from skelcast.node.transport import Publisher

    out = tmp_path / "session.mcap"
    config = shipped_config({"publish.endpoint": free_endpoint, "record.path": str(out)})
    taken = Publisher(free_endpoint) if failure == "endpoint-taken" else None
    try:
        argv = ["run", "--config", str(config)]
        if failure == "serial-port-typo":
            argv += ["--driver", "serial", "--port", str(tmp_path / "ttyTYPO")]
        assert main(argv) == 2
    finally:
        if taken:
            taken.close()
    assert not out.exists()
    expected = (f"cannot bind the publisher to {free_endpoint}" if taken
                else f"driver serial failed: serial port {tmp_path / 'ttyTYPO'} does not exist")
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert any(m.startswith(expected) for m in errors), errors


# --- data roots: an evaluation with no data fails, a plain install names no data ------------------------------

def test_evaluate_with_no_data_exits_2_naming_where_it_looked(tmp_path, caplog):
    assert main(["evaluate", "--h36m-root", str(tmp_path)]) == 2
    [message] = error_messages(caplog)
    assert message == (f"no Human3.6M data to evaluate: no action of subject 11 has both subaction files "
                       f"(S11/<action>_1.txt and _2.txt, or .txt.gz) in {tmp_path}; set [data] h36m_root or pass "
                       "--h36m-root")
    assert "skipping" not in caplog.text


def test_positions_evaluate_with_an_empty_cmu_root_exits_2_naming_it(tmp_path, caplog, h36m_root):
    assert main(["evaluate", "--metric", "positions", "--h36m-root", str(h36m_root), "--cmu-root", str(tmp_path)]) == 2
    [message] = error_messages(caplog)
    assert message == f"no CMU data to evaluate: no <action>/<action>_<n>.txt or .txt.gz file in {tmp_path}"


@pytest.fixture
def installed_config(tmp_path, monkeypatch):
    """The packaged config as a plain (non-editable) install has it, a file of its own inside the package, and a
    working directory without a config.toml."""
    import skelcast.node.config as node_config

    copy = tmp_path / "site-packages" / "skelcast" / "node" / "default_config.toml"
    copy.parent.mkdir(parents=True)
    copy.write_text((REPO / "config.toml").read_text())
    monkeypatch.setattr(node_config, "PACKAGED_CONFIG", copy)
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    return copy


def test_config_after_a_plain_install_sets_no_data_roots(installed_config, capsys):
    assert main(["config"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[:3] == ["[data]", "h36m_root = None", "cmu_root = None"]  # not a folder inside site-packages
    assert lines[-1] == ("# [data] roots are not set: the installed package's config names no data (write a "
                         "config.toml that sets them)")


@pytest.mark.parametrize("argv, key, flag", [
    (["evaluate"], "h36m_root", "--h36m-root"),
    (["baseline"], "h36m_root", "--h36m-root"),
    (["make-demo", "--out", "demo.mcap"], "cmu_root", "--cmu-root"),
    (["datasets"], "h36m_root", "--config"),
])
def test_data_commands_after_a_plain_install_say_how_to_set_the_root(installed_config, caplog, argv, key, flag):
    assert main(argv) == 2
    [message] = error_messages(caplog)
    assert message == (f"[data] {key} is not set: the installed package's config (used when there is no ./config.toml) "
                       f"names no data; pass {flag}, or --config with a config.toml that sets it")
