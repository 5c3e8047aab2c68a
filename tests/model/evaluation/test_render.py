"""Pictures of motion: model/evaluation/render.py and `skelcast render`."""

import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from matplotlib import animation
from onnx import TensorProto, helper
from PIL import Image

from skelcast.model.data.recording import write_recording
from skelcast.model.evaluation.render import Motion, RenderError, render
from skelcast.model.runtime.contract import Contract, SkeletonFrame
from skelcast.node.cli import main

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "model/data/clips/cmu_walking.mcap"
XYZ_MODEL = REPO / "model/weights/mhu_xyz_adaptive_real_lean.onnx"


def walking_motion(observed=30, future=10):
    """A stick figure sliding forward 4 cm a frame, so every frame differs."""
    rng = np.random.default_rng(0)
    body = rng.normal(scale=0.3, size=(17, 3)) + [0.0, 0.0, 1.0]
    track = np.stack([body + [0.04 * k, 0.0, 0.0] for k in range(observed + future)]).astype(np.float32)
    return Motion(track[:observed], track[observed:], track[observed:] + 0.02, 0.04)


@pytest.mark.slow
def test_png_strip_is_a_valid_image_of_eight_panels(tmp_path):
    out = tmp_path / "strip.png"
    assert render(walking_motion(), out, "test") == 8
    with Image.open(out) as image:
        assert image.format == "PNG" and image.width > 4 * image.height


@pytest.mark.slow
def test_gif_has_one_frame_per_observed_and_future_frame(tmp_path):
    out = tmp_path / "motion.gif"
    assert render(walking_motion(observed=30, future=10), out) == 40
    with Image.open(out) as image:
        assert image.format == "GIF" and image.n_frames == 40


def test_frames_are_stamped_relative_to_the_last_observed_frame():
    frames = walking_motion(observed=30, future=10).frames()
    assert frames[29][0] == 0.0 and set(frames[29][1]) == {"observed"}
    assert frames[30][0] == pytest.approx(0.04) and set(frames[30][1]) == {"truth", "forecast"}
    assert frames[0][0] == pytest.approx(-29 * 0.04)


def test_unknown_suffix_and_missing_ffmpeg_are_clear_errors(tmp_path):
    with pytest.raises(RenderError, match="write a .png"):
        render(walking_motion(), tmp_path / "motion.jpg")
    if animation.writers.is_available("ffmpeg"):
        assert render(walking_motion(), tmp_path / "motion.mp4") == 40
    else:
        with pytest.raises(RenderError, match="needs ffmpeg"):
            render(walking_motion(), tmp_path / "motion.mp4")


@pytest.mark.slow
def test_render_command_draws_the_demo_clip_with_the_node_model(tmp_path, capsys):
    out = tmp_path / "demo.gif"
    assert main(["render", "--clip", str(DEMO), "--model", str(XYZ_MODEL), "--start", "3", "--out", str(out)]) == 0
    assert "40 frames" in capsys.readouterr().out
    with Image.open(out) as image:
        assert image.n_frames == 40


def zero_velocity_expmap_onnx(path):
    """A stand-in exp-map model with the export's contract: history [N, 30, 99] -> forecast [N, 25, 99]."""
    last = helper.make_node("Slice", ["history", "start", "end", "axis"], ["last"])
    tiled = helper.make_node("Tile", ["last", "repeats"], ["forecast"])
    graph = helper.make_graph(
        [last, tiled], "zero_velocity",
        [helper.make_tensor_value_info("history", TensorProto.FLOAT, ["N", 30, 99])],
        [helper.make_tensor_value_info("forecast", TensorProto.FLOAT, ["N", 25, 99])],
        [helper.make_tensor("start", TensorProto.INT64, [1], [29]), helper.make_tensor("end", TensorProto.INT64, [1], [30]),
         helper.make_tensor("axis", TensorProto.INT64, [1], [1]),
         helper.make_tensor("repeats", TensorProto.INT64, [3], [1, 25, 1])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    for key, value in Contract("expmap", 25).metadata().items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))


def test_render_command_draws_an_expmap_model_root_relative(tmp_path, h36m_root, capsys):
    model = tmp_path / "zero_velocity.onnx"
    zero_velocity_expmap_onnx(model)
    out = tmp_path / "walking.png"
    clip = next((h36m_root / "S11").glob("walking_1.txt*"))
    assert main(["render", "--clip", str(clip), "--model", str(model), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out and out.stat().st_size > 0


def test_render_command_names_a_short_clip_a_wrong_rate_and_a_missing_track(tmp_path, caplog):
    pose = np.zeros((17, 3), np.float32)
    confidence = np.ones(17, np.float32)
    short = tmp_path / "short.mcap"
    write_recording(short, [SkeletonFrame(k * 40_000_000, pose, confidence) for k in range(20)])
    slow = tmp_path / "slow.mcap"
    write_recording(slow, [SkeletonFrame(k * 100_000_000, pose, confidence) for k in range(50)])
    out = str(tmp_path / "x.png")
    assert main(["render", "--clip", str(short), "--out", out]) == 2
    assert main(["render", "--clip", str(slow), "--out", out]) == 2
    assert main(["render", "--clip", str(DEMO), "--track", "7", "--out", out]) == 2
    errors = " ".join(r.getMessage() for r in caplog.records if r.levelname == "ERROR")
    assert "20 frames; 30 observed frames from --start 0.0 s need 30" in errors
    assert "frames 100.0 ms apart; render draws 25 Hz clips" in errors
    assert "no frames of track 7 (tracks: [0])" in errors


def test_without_matplotlib_render_names_the_extra_to_install(monkeypatch, tmp_path, caplog):
    from skelcast.model.data.demo_clip import DEMO_CLIP

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now fails, as after `pip install .`
    assert main(["render", "--clip", str(DEMO_CLIP), "--out", str(tmp_path / "strip.png")]) == 2
    assert "drawing needs matplotlib, the render extra: pip install 'skelcast[render]'" in caplog.text


@pytest.mark.slow
def test_render_command_compares_models_in_a_grid_of_the_truth_and_each_forecast(tmp_path, capsys):
    out = tmp_path / "compare.png"
    models = [str(XYZ_MODEL), str(REPO / "model/weights/constant_velocity_xyz.onnx")]
    assert main(["render", "--clip", str(DEMO), "--model", *models, "--start", "3", "--out", str(out)]) == 0
    # 3 rows (truth, two models) x (the last observed pose + 80, 160, 320, 400 ms: a 10-step forecast)
    assert f"wrote {out}: 15 panels" in capsys.readouterr().out
    with Image.open(out) as image:
        assert image.format == "PNG" and image.width > image.height
    assert main(["render", "--clip", str(DEMO), "--model", *models, "--out", str(tmp_path / "compare.gif")]) == 2
