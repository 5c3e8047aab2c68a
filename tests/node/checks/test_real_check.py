"""`skelcast real-check`: the real recordings replayed through the node, the published forecast never worse than
the better of the model and holding the pose."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from skelcast.node.checks.real import run_real_check

REPO = Path(__file__).resolve().parents[3]
MODEL = REPO / "model" / "weights" / "mhu_xyz_adaptive_real_lean.onnx"


@pytest.mark.slow
def test_the_published_forecast_is_no_worse_than_the_better_expert_on_a_real_sensor(real_root):
    check = run_real_check(MODEL, real_root, "test", ["kinectc3d"])
    (sensor,) = check.sensors
    assert sensor.recordings == 1 and 30 < sensor.seconds < 35
    assert len(sensor.counted) == 3
    for stretch in sensor.counted:
        assert stretch.error_mm["published"] <= 1.02 * min(stretch.error_mm["model"], stretch.error_mm["zero_velocity"])
        assert 0.9 <= stretch.coverage <= 0.99
    assert sensor.weights.sum(axis=0) == pytest.approx(1.0)


@pytest.mark.slow
def test_the_command_prints_each_folder_and_the_summary(real_root):
    run = subprocess.run([sys.executable, "-m", "skelcast.node.cli", "real-check", "--real", str(real_root),
                          "--source", "kinectron", "--source", "kinectc3d", "--model", str(MODEL)],
                         capture_output=True, text=True, cwd=REPO, check=True)
    assert re.search(r"^kinectc3d: 1 recordings, 32 s, 3 stretches counted", run.stdout, re.MULTILINE)
    assert re.search(r"^kinectron: 1 recordings, 10 s, 0 stretches counted", run.stdout, re.MULTILINE)
    assert re.search(r"^all 3 stretches: worst ratio \d\.\d{3}", run.stdout, re.MULTILINE)
    missing = subprocess.run([sys.executable, "-m", "skelcast.node.cli", "real-check", "--real", "/nowhere"],
                             capture_output=True, text=True, cwd=REPO, check=False)
    assert missing.returncode == 2 and "not a folder of real recordings" in missing.stderr


@pytest.mark.slow
def test_the_command_replays_with_the_configs_mixture(real_root, tmp_path):
    unmixed = tmp_path / "config.toml"
    text = (REPO / "config.toml").read_text()
    unmixed.write_text(re.sub(r"(?m)^expert_learning_rate = .*$", "expert_learning_rate = 0.0", text))
    run = subprocess.run([sys.executable, "-m", "skelcast.node.cli", "real-check", "--real", str(real_root),
                          "--source", "kinectron", "--model", str(MODEL), "--config", str(unmixed)],
                         capture_output=True, text=True, cwd=REPO, check=True)
    assert "weights at the end, step 1 / 10: model 1.00 / 1.00," in run.stdout  # the model's forecast, unmixed
