"""node/cli/: what a command writes (never a shipped model or an existing file without --force) and what it says when
an extra it needs is not installed (exit 2, one line naming the extra, no traceback)."""

import argparse
import logging
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.node.cli import main
from skelcast.node.cli.common import SHIPPED_MODELS, is_shipped_model
from skelcast.node.cli.training import export_path

REPO = Path(__file__).resolve().parents[2]
# The config's model: a shipped file every checkout and install has.
SHIPPED = SHIPPED_MODELS / "mhu_xyz_adaptive_real_lean.onnx"


def error_messages(caplog):
    return [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR and r.name == "skelcast"]


@pytest.fixture
def existing(tmp_path):
    """A file that is there already, with what it holds."""
    path = tmp_path / "existing"
    path.write_bytes(b"keep me")
    return path


@pytest.mark.parametrize("argv", [
    ["export", "--checkpoint", "runs/x/checkpoint.pt", "--out", "{out}"],
    ["quantize", "--model", str(SHIPPED), "--out", "{out}"],
    ["lean", "--model", str(SHIPPED), "--out", "{out}"],
    ["baseline", "--out", "{out}"],
    ["make-demo", "--out", "{out}"],
    ["render", "--clip", str(DEMO_CLIP), "--out", "{out}"],
    ["transfer", "--clip", "walking_1.txt", "--to", "walking", "--out", "{out}"],
    ["evaluate", "--json", "{out}"],
    ["fit-radius", "--model", "{copy}", "--json", "{out}"],
    ["separation-check", "--robot", "1", "0", "1", "--model", str(SHIPPED), "--clips", str(DEMO_CLIP),
     "--picture", "{out}"],
], ids=lambda argv: argv[0])
def test_a_command_never_overwrites_an_existing_file_without_force(tmp_path, existing, caplog, argv):
    argv = [a.format(out=existing, copy=tmp_path / "copy.onnx") for a in argv]
    assert main(argv) == 2
    assert error_messages(caplog) == [f"{existing} exists: pass --force to overwrite it"]
    assert existing.read_bytes() == b"keep me"


@pytest.mark.parametrize("argv", [
    ["quantize", "--model", str(SHIPPED), "--out", "{new}"],
    ["lean", "--model", str(SHIPPED), "--out", "{new}"],
    ["baseline", "--out", "{new}"],
    ["export", "--combine", str(SHIPPED), str(SHIPPED), "--out", "{new}"],
], ids=lambda argv: argv[0])
def test_a_command_never_writes_into_the_shipped_models_without_force(caplog, argv):
    new = SHIPPED_MODELS / "not_there.onnx"
    assert main([a.format(new=new) for a in argv]) == 2
    assert error_messages(caplog) == [f"{new} is a shipped model (model/weights/): pass --force to replace it"]
    assert not new.exists()


@pytest.mark.parametrize("command", ["fit-radius", "fit-safety"])
def test_fitting_into_a_shipped_model_in_place_needs_force(caplog, command):
    before = SHIPPED.stat().st_mtime_ns
    assert main([command, "--model", str(SHIPPED)]) == 2
    assert error_messages(caplog) == [(f"{SHIPPED} is a shipped model (model/weights/): {command} rewrites its "
                                       "metadata in place; pass --force to rewrite it, or give a copy")]
    assert SHIPPED.stat().st_mtime_ns == before


def test_quantize_with_force_replaces_an_existing_file(tmp_path, existing, capsys):
    assert main(["quantize", "--model", str(SHIPPED), "--out", str(existing), "--to", "fp16", "--force"]) == 0
    assert f"wrote {existing}" in capsys.readouterr().out and existing.read_bytes() != b"keep me"


def test_export_writes_beside_the_checkpoint_by_default_and_a_combination_needs_out(caplog):
    def args(**given):
        return argparse.Namespace(**({"out": None, "combine": None, "checkpoint": None} | given))

    assert export_path(args(checkpoint=Path("runs/mhu_xyz/checkpoint.pt"))) == Path("runs/mhu_xyz/mhu_xyz.onnx")
    assert export_path(args(checkpoint=Path("c.pt"), out=Path("x.onnx"))) == Path("x.onnx")
    assert main(["export", "--combine", str(SHIPPED), str(SHIPPED)]) == 2
    assert error_messages(caplog) == ["export --combine needs --out FILE: the combined model's new file"]


def test_the_shipped_models_folder_is_recognised_from_a_clone_and_the_package():
    assert is_shipped_model(SHIPPED) and is_shipped_model(REPO / "model" / "weights" / "new.onnx")
    assert not is_shipped_model(REPO / "runs" / "new.onnx") and not is_shipped_model(Path("model") / "new.onnx")


# Each command in the same process with torch made unimportable, as after a plain `pip install skelcast`.
WITHOUT_TORCH = """
import sys

sys.modules["torch"] = None
from skelcast.node.cli import main

for argv in {commands!r}:
    print(argv[0], main(argv), flush=True)
"""


@pytest.mark.slow
def test_the_torch_commands_name_the_train_extra_and_quantize_runs_without_torch(tmp_path):
    commands = [["train", "--config", str(REPO / "model/configs/mhu_full.toml"), "--run-dir", str(tmp_path / "run")],
                ["export", "--checkpoint", str(tmp_path / "checkpoint.pt"), "--out", str(tmp_path / "e.onnx")],
                ["lean", "--model", str(SHIPPED), "--out", str(tmp_path / "lean.onnx")],
                ["quantize", "--model", str(SHIPPED), "--out", str(tmp_path / "fp16.onnx"), "--to", "fp16"]]
    result = subprocess.run([sys.executable, "-c", textwrap.dedent(WITHOUT_TORCH.format(commands=commands))],
                            cwd=tmp_path, capture_output=True, text=True, check=False, timeout=300)
    lines = result.stdout.splitlines()
    assert lines[:3] == ["train 2", "export 2", "lean 2"] and lines[-1] == "quantize 0", result.stderr
    assert "Traceback" not in result.stderr
    errors = [line.partition(" ERROR skelcast: ")[2] for line in result.stderr.splitlines() if " ERROR " in line]
    assert errors == [f"skelcast {name} needs the train extra (import of torch halted; None in sys.modules): "
                      "pip install 'skelcast[train]'" for name in ("train", "export", "lean")]
    assert (tmp_path / "fp16.onnx").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("option, message", [("--cmu-root", "CMU root not found: {root}"),
                                             ("--real", "real recordings root not found: {root}")])
def test_fit_safety_names_a_missing_calibration_folder_and_leaves_the_file(h36m_root, tmp_path, caplog, option,
                                                                         message):
    import shutil

    model, root = tmp_path / "m.onnx", tmp_path / "absent"
    shutil.copy(SHIPPED, model)
    before = model.read_bytes()
    assert main(["fit-safety", "--model", str(model), "--h36m-root", str(h36m_root), option, str(root)]) == 2
    assert error_messages(caplog) == [message.format(root=root)]
    assert model.read_bytes() == before
