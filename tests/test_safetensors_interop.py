"""Weights files: written by Python's safetensors and loaded by smcd, and the reverse."""

import json
import pickle

import numpy as np
import pytest
import smcd
from _reference import random_net

st = pytest.importorskip("safetensors.numpy")


def metadata(activation, dropout, layout):
    return {
        "format": "smcd-mlp/1",
        "activation": activation,
        "dropout": str(dropout),
        "mask_layout": json.dumps([{"layer": k, "width": w} for k, w in layout]),
    }


def test_file_written_by_python_loads(tmp_path):
    rng = np.random.default_rng(0)
    net = random_net(rng, [3, 16, 12, 2], activation="tanh", dropout=0.25, mask_layers=[0, 1])
    tensors = {}
    for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        tensors[f"layers.{i}.weight"] = w
        tensors[f"layers.{i}.bias"] = b
    path = tmp_path / "py.safetensors"
    st.save_file(tensors, str(path), metadata=metadata("tanh", 0.25, [(0, 16), (1, 12)]))

    model = smcd.MaskedMlp.load(path)  # a pathlib.Path
    assert model == net.smcd()
    assert model.mask_layers == [0, 1] and model.activation == "tanh" and model.dropout == 0.25
    x = rng.standard_normal((4, 3)).astype(np.float32)
    mask = rng.random(model.mask_dim) < 0.5
    np.testing.assert_allclose(
        model.forward(x, mask=mask), net.forward(x, mask), rtol=1e-5, atol=1e-5
    )
    assert smcd.MaskedMlp.load(str(path)) == model  # and a str


def test_file_written_by_smcd_reads_in_python(tmp_path):
    rng = np.random.default_rng(1)
    net = random_net(rng, [2, 8, 8, 2], dropout=0.5, mask_layers=[1])
    model = net.smcd()
    path = tmp_path / "smcd.safetensors"
    model.save(path)
    tensors = st.load_file(str(path))
    assert sorted(tensors) == sorted(
        f"layers.{i}.{k}" for i in range(3) for k in ("weight", "bias")
    )
    for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        assert tensors[f"layers.{i}.weight"].dtype == np.float32
        np.testing.assert_array_equal(tensors[f"layers.{i}.weight"], w)
        np.testing.assert_array_equal(tensors[f"layers.{i}.bias"], b)
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as f:
        meta = f.metadata()
    assert meta["format"] == "smcd-mlp/1" and meta["activation"] == "relu"
    assert float(meta["dropout"]) == 0.5
    assert json.loads(meta["mask_layout"]) == [{"layer": 1, "width": 8}]
    # Round trip, through files, bytes and pickle.
    assert smcd.MaskedMlp.load(path) == model
    assert smcd.MaskedMlp.from_bytes(model.to_bytes()) == model
    assert st.load(model.to_bytes()).keys() == tensors.keys()
    assert pickle.loads(pickle.dumps(model)) == model


def test_torch_state_dict_saved_with_safetensors_converts(tmp_path):
    """The usual PyTorch route: save_file(module.state_dict()) -> load_file -> from_torch."""
    rng = np.random.default_rng(2)
    net = random_net(rng, [2, 8, 8, 2], mask_layers=[1])
    tensors = {}
    for i, (w, b) in zip([0, 2, 5], zip(net.weights, net.biases, strict=True), strict=True):
        tensors[f"{i}.weight"], tensors[f"{i}.bias"] = w, b
    path = tmp_path / "torch.safetensors"
    st.save_file(tensors, str(path))
    model = smcd.MaskedMlp.from_torch(st.load_file(str(path)), mask_layers="last", dropout=0.5)
    assert model == net.smcd()
