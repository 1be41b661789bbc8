"""The exported ONNX graphs against the Burn forward of the same weights, in onnxruntime (CPU):
every network in the small and the paper presets, the tiny trained runs, the dynamic batch, the
metadata, and the Python example of docs/deployment.md."""

from __future__ import annotations

import json
import re

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from safetensors.numpy import load_file

import dualpose
from conftest import REPO

# Of each output's largest magnitude; measured at most 1e-5 (docs/deployment.md).
TOLERANCE = 1e-4


def _session(path, optimise: bool) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.graph_optimization_level = (
        ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if optimise
        else ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    )
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def _sample(path):
    tensors = load_file(str(path))
    inputs = {k[len("input/") :]: v for k, v in tensors.items() if k.startswith("input/")}
    outputs = {k[len("output/") :]: v for k, v in tensors.items() if k.startswith("output/")}
    return inputs, outputs


def _assert_close(got: dict, expected: dict) -> None:
    assert got.keys() >= expected.keys()
    for name, want in expected.items():
        have = got[name]
        assert have.shape == want.shape, name
        if want.dtype.kind == "i":
            np.testing.assert_array_equal(have, want, err_msg=name)
        else:
            scale = max(float(np.abs(want).max()), 1e-6)
            error = float(np.abs(have - want).max())
            assert error <= TOLERANCE * scale, f"{name}: {error:.3g} against {scale:.3g}"


def _check_export(model, sample, kind: str) -> onnx.ModelProto:
    proto = onnx.load(str(model))
    onnx.checker.check_model(proto)
    assert proto.opset_import[0].version == 17 and proto.ir_version == 8
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["kind"] == kind and meta["version"] == dualpose.__version__
    inputs, expected = _sample(sample)
    graph_inputs = [i.name for i in proto.graph.input]
    assert sorted(graph_inputs) == sorted(inputs)
    assert sorted(o.name for o in proto.graph.output) == sorted(expected)
    for optimise in (False, True):
        session = _session(model, optimise)
        names = [o.name for o in session.get_outputs()]
        got = dict(zip(names, session.run(names, inputs)))
        _assert_close(got, expected)
    return proto


@pytest.mark.parametrize("preset", ["small", "paper"])
@pytest.mark.parametrize("kind", ["dualposenet", "vinet", "vinet-ts"])
def test_every_network_equals_the_burn_forward(tmp_path, kind, preset):
    model, sample = tmp_path / "model.onnx", tmp_path / "sample.safetensors"
    meta = dualpose.export_onnx(model, untrained=f"{kind}:{preset}", seed=3, sample=sample)
    assert meta["preset"] == preset and meta["checkpoint"] == "untrained (seed 3)"
    assert json.loads(meta["class_names"])[0] == "bottle"
    _check_export(model, sample, kind)


@pytest.mark.parametrize("kind", ["dualposenet", "vinet"])
def test_the_batch_dimension_is_dynamic(tmp_path, kind):
    model, sample = tmp_path / "model.onnx", tmp_path / "sample.safetensors"
    dualpose.export_onnx(model, untrained=f"{kind}:small", sample=sample, sample_batch=2)
    inputs, expected = _sample(sample)
    session = _session(model, True)
    names = [o.name for o in session.get_outputs()]
    for rows in ([0], [1, 0, 1]):
        got = dict(zip(names, session.run(names, {k: v[rows] for k, v in inputs.items()})))
        _assert_close(got, {k: v[rows] for k, v in expected.items()})


def test_a_trained_dualposenet_exports_with_its_checkpoint(tiny_run, tmp_path, cli):
    run, _ = tiny_run
    model, sample = tmp_path / "model.onnx", tmp_path / "sample.safetensors"
    text = cli("export", "--format", "onnx", "--checkpoint", run, "--out", model, "--sample", sample)
    assert "dualposenet network (custom)" in text or "dualposenet network (small)" in text
    proto = _check_export(model, sample, "dualposenet")
    meta = {p.key: p.value for p in proto.metadata_props}
    checkpoints = sorted((run / "checkpoints").glob("step-*"))
    state = json.loads((checkpoints[-1] / "state.json").read_text())
    assert meta["checkpoint_checksum"] == "xxh3:" + state["checksums"]["model.bpk"]
    assert meta["checkpoint_step"] == str(state["step"]) and meta["grid"] == "32"


def test_a_trained_vinet_exports_both_networks(tiny_vinet_run, tmp_path):
    run = tiny_vinet_run
    for folder, kind in ((run, "vinet"), (run / "ts", "vinet-ts")):
        model, sample = tmp_path / f"{kind}.onnx", tmp_path / f"{kind}.safetensors"
        meta = dualpose.export_onnx(model, folder, sample=sample, sample_batch=3)
        assert meta["kind"] == kind
        _check_export(model, sample, kind)


def test_ts_inputs_are_the_neighbourhoods_the_graph_was_checked_on(tiny_vinet_run, tmp_path):
    folder = tiny_vinet_run / "ts"
    model, sample = tmp_path / "ts.onnx", tmp_path / "ts.safetensors"
    dualpose.export_onnx(model, folder, sample=sample, sample_batch=2)
    inputs, expected = _sample(sample)
    features = inputs["features"].reshape(2, -1, 6)
    made = dualpose.ts_inputs(folder, features[..., :3], features[..., 3:], inputs["classes"])
    assert made.keys() == inputs.keys()
    for name, value in inputs.items():
        np.testing.assert_array_equal(made[name], value, err_msg=name)
    got = _session(model, True).run(["translation", "size"], made)
    _assert_close(dict(zip(["translation", "size"], got)), expected)
    with pytest.raises(ValueError, match="not VI-Net's translation-and-size network"):
        dualpose.ts_inputs(tiny_vinet_run, features[..., :3], features[..., 3:], [0, 0])


def test_the_second_stage_exports_one_iteration(tiny_iterative_run, tmp_path):
    model, sample = tmp_path / "refiner.onnx", tmp_path / "refiner.safetensors"
    meta = dualpose.export_onnx(model, tiny_iterative_run / "iterative", sample=sample)
    assert meta["kind"] == "dualposenet-iterative"
    assert json.loads(meta["class_names"])[0] == "002_master_chef_can"
    _check_export(model, sample, "dualposenet-iterative")
    # Trained: its residual is not the identity the zero output layers start from.
    _, expected = _sample(sample)
    assert np.abs(expected["delta_translation"]).max() > 0


def test_bad_export_arguments_name_what_is_wrong(tmp_path):
    out = tmp_path / "model.onnx"
    with pytest.raises(ValueError, match="preset \"large\""):
        dualpose.export_onnx(out, untrained="dualposenet:large")
    with pytest.raises(ValueError, match="kind \"posenet\""):
        dualpose.export_onnx(out, untrained="posenet:small")
    with pytest.raises(ValueError, match="one of checkpoint and untrained"):
        dualpose.export_onnx(out)
    with pytest.raises(FileNotFoundError, match="nowhere"):
        dualpose.export_onnx(out, tmp_path / "nowhere")
    assert not out.exists()


def test_the_deployment_example_gives_the_poses_of_dualpose_infer(tiny_run, tmp_path, monkeypatch):
    run, data = tiny_run
    text = (REPO / "docs" / "deployment.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    frame = data / "Real" / "test" / "scene_1" / "0000"
    replacements = {
        "RUN": repr(str(run)),
        "FRAME": repr(str(frame)),
        "CAMERA": "(591.0125, 590.16775, 322.525, 244.11084)",
    }
    for name, value in replacements.items():
        code, count = re.subn(rf"^{name} = .*$", f"{name} = {value}", code, flags=re.M)
        assert count == 1, name
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "docs/deployment.md", "exec"), namespace)
    assert len(namespace["poses"]) >= 1 and (tmp_path / "dualposenet.onnx").is_file()
