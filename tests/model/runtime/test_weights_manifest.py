"""model/weights/manifest.toml lists every model file as it is, and the wheel installs exactly the defaults that fit."""

import tomllib
from pathlib import Path

import pytest

from skelcast.model.runtime.contract import ModelFileError
from skelcast.model.runtime.weights_manifest import (
    WHEEL_BUDGET_BYTES,
    file_sha256,
    main,
    manifest_entry,
    read_manifest,
    repository_model,
)

REPO = Path(__file__).resolve().parents[3]
WEIGHTS = REPO / "model" / "weights"  # the repository's folder: an installed wheel holds only its share of it
MANIFEST = WEIGHTS / "manifest.toml"
FILES = read_manifest(MANIFEST)


def test_every_file_in_the_folder_is_listed_once_with_its_sha256_and_size():
    present = {path.name for path in WEIGHTS.iterdir()} - {MANIFEST.name}
    listed = [entry.file for entry in FILES.values()]
    assert len(listed) == len(set(listed)), "a file listed under two roles"
    assert present == set(listed), f"not listed: {sorted(present - set(listed))}, absent: {sorted(set(listed) - present)}"
    for entry in FILES.values():
        path = WEIGHTS / entry.file
        assert (path.stat().st_size, file_sha256(path)) == (entry.size, entry.sha256), entry.role


def test_the_wheel_installs_exactly_the_files_commands_use_by_default_within_its_budget():
    package_data = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    installed = {p.removeprefix("weights/") for p in package_data["skelcast.model"] if p.startswith("weights/")}
    assert installed == {MANIFEST.name} | {entry.file for entry in FILES.values() if entry.wheel}
    wheel_bytes = sum(entry.size for entry in FILES.values() if entry.wheel)
    assert wheel_bytes < WHEEL_BUDGET_BYTES - 2_000_000  # the code, configs and demo clip need the rest
    for entry in FILES.values():
        if entry.wheel:
            assert entry.used_by, f"{entry.file} is installed but no command uses it by default"
        elif entry.used_by:  # a default left out only where it does not fit
            assert wheel_bytes + entry.size > WHEEL_BUDGET_BYTES, f"{entry.file} fits the wheel: install it"


def test_the_node_default_is_the_manifests_node_model():
    config = tomllib.loads((REPO / "config.toml").read_text())
    assert config["model"]["path"] == f"package:model/weights/{FILES['node'].file}"


def test_a_files_table_is_printed_from_the_file_and_its_metadata(capsys):
    entry = FILES["baseline"]
    printed = tomllib.loads(manifest_entry(WEIGHTS / entry.file, "baseline"))["baseline"]
    assert (printed["file"], printed["sha256"], printed["size"]) == (entry.file, entry.sha256, entry.size)
    assert printed["training_data"] == entry.training_data  # from the file's metadata
    assert main([str(WEIGHTS / FILES["node"].file), "node"]) == 0
    assert "lean of mhu_xyz_adaptive_real.onnx" in tomllib.loads(capsys.readouterr().out)["node"]["made_from"]
    assert main([str(WEIGHTS / "absent.onnx"), "absent"]) == 2
    assert "model file not found" in capsys.readouterr().err


def test_a_manifest_table_with_a_missing_key_is_named(tmp_path):
    bad = tmp_path / "manifest.toml"
    bad.write_text('[node]\nfile = "x.onnx"\n')
    with pytest.raises(ModelFileError, match=r"manifest.toml: \[node\] must have exactly the keys"):
        read_manifest(bad)


def test_a_file_the_wheel_leaves_out_says_where_to_get_it(tmp_path, monkeypatch, caplog):
    from skelcast.model.runtime import weights_manifest
    from skelcast.node.cli import main

    assert repository_model(FILES["node"].file) == weights_manifest.WEIGHTS / FILES["node"].file  # installed
    with pytest.raises(ModelFileError, match=r"absent.onnx is not installed: .* model/weights/absent.onnx in the "
                                             r"skelcast repository"):
        repository_model("absent.onnx")
    monkeypatch.setattr(weights_manifest, "WEIGHTS", tmp_path)  # as installed from the wheel
    assert main(["transfer", "--clip", "walking_1.txt", "--to", "walking", "--out", str(tmp_path / "t.png")]) == 2
    assert f"the wheel leaves {FILES['transfer'].file} out" in caplog.text
