"""Bad input raises the right exception with a message naming what was expected, and a rejected
step leaves the filter exactly as it was."""

import json

import numpy as np
import pytest
import smcd
from _reference import random_net


@pytest.fixture
def net():
    return random_net(np.random.default_rng(0), [2, 16, 12, 2], mask_layers=[0, 1])


@pytest.fixture
def model(net):
    return net.smcd()


def snapshot(f):
    return {
        "masks": f.masks,
        "weights": f.weights,
        "log_weights": f.log_weights,
        "mmse": f.mmse_mask(),
        "scalars": (f.ess, f.log_evidence, f.steps),
    }


def assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_exception_tree():
    for cls in (smcd.ShapeError, smcd.NonFiniteError, smcd.InvalidParameterError):
        assert issubclass(cls, smcd.SmcdError) and issubclass(cls, ValueError)
    assert issubclass(smcd.DtypeError, smcd.SmcdError) and issubclass(smcd.DtypeError, TypeError)
    for cls in (smcd.WeightsFileError, smcd.DegenerateWeightsError):
        assert issubclass(cls, smcd.SmcdError)
    assert issubclass(smcd.SmcdError, Exception)
    assert smcd.ShapeError.__module__ == "smcd._smcd"


def test_wrong_shapes_name_expected_and_actual(model):
    with pytest.raises(smcd.ShapeError, match=r"x: expected shape \(2,\) or \(B, 2\), got \(3,\)"):
        model.forward(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match=r"got \(2, 2, 2\)"):
        model.forward(np.zeros((2, 2, 2), np.float32))
    with pytest.raises(
        smcd.ShapeError, match=r"mask: expected shape \(28,\) or \(4, 28\).*got \(5, 28\)"
    ):
        model.forward(np.zeros((4, 2), np.float32), mask=np.ones((5, 28), np.float32))
    with pytest.raises(smcd.ShapeError, match=r"mask: expected shape \(28,\).*got \(27,\)"):
        model.jacobian(np.zeros(2, np.float32), mask=np.ones(27, np.float32))
    f = smcd.SmcdFilter(model, n_particles=20)
    with pytest.raises(smcd.ShapeError, match=r"z: expected shape \(2,\), got \(3,\)"):
        f.step(np.zeros(2), np.zeros(3))
    with pytest.raises(smcd.ShapeError, match=r"x: expected shape \(2,\), got \(1, 2\)"):
        f.step(np.zeros((1, 2)), np.zeros(2))
    with pytest.raises(smcd.ShapeError, match=r"zs: expected shape \(5, 2\), got \(4, 2\)"):
        f.run(np.zeros((5, 2)), np.zeros((4, 2)))
    with pytest.raises(smcd.ShapeError, match=r"masks: expected shape \(20, 28\), got \(20, 27\)"):
        f.set_masks(np.ones((20, 27), bool))
    with pytest.raises(smcd.ShapeError, match=r"predict_particles|x: expected shape \(2,\)"):
        f.predict_particles(np.zeros((3, 2)))


def test_constructor_shapes_and_parameters(net):
    w, b = net.weights, net.biases
    with pytest.raises(
        smcd.ShapeError, match=r"weights\[1\]: expected shape \(out, 16\).*got \(12, 15\)"
    ):
        smcd.MaskedMlp(
            [w[0], np.zeros((12, 15), np.float32), w[2]], b, dropout=0.5, mask_layers="last"
        )
    with pytest.raises(smcd.ShapeError, match=r"biases\[2\]: expected shape \(2,\), got \(3,\)"):
        smcd.MaskedMlp(w, [b[0], b[1], np.zeros(3)], dropout=0.5, mask_layers="last")
    with pytest.raises(smcd.ShapeError, match="3 weights and 2 biases"):
        smcd.MaskedMlp(w, b[:2], dropout=0.5, mask_layers="last")
    with pytest.raises(smcd.InvalidParameterError, match="dropout"):
        smcd.MaskedMlp(w, b, dropout=1.0, mask_layers="last")
    with pytest.raises(smcd.InvalidParameterError, match="mask layer 2"):
        smcd.MaskedMlp(w, b, dropout=0.5, mask_layers=[2])
    with pytest.raises(smcd.InvalidParameterError, match="first"):
        smcd.MaskedMlp(w, b, dropout=0.5, mask_layers="first")
    with pytest.raises(smcd.InvalidParameterError, match="activation"):
        smcd.MaskedMlp(w, b, dropout=0.5, mask_layers="last", activation="gelu")
    with pytest.raises(smcd.NonFiniteError):
        smcd.MaskedMlp([np.full_like(w[0], np.nan), w[1], w[2]], b, dropout=0.5, mask_layers="last")
    model = smcd.MaskedMlp(w, b, dropout=0.5, mask_layers="last")
    with pytest.raises(smcd.InvalidParameterError, match="n_particles"):
        smcd.SmcdFilter(model, n_particles=0)
    with pytest.raises(smcd.InvalidParameterError, match="flip_prob"):
        smcd.SmcdFilter(model, flip_prob=1.5)
    with pytest.raises(smcd.InvalidParameterError, match="sigma_obs"):
        smcd.SmcdFilter(model, sigma_obs=0.0)
    with pytest.raises(smcd.ShapeError, match="sigma_obs"):
        smcd.SmcdFilter(model, sigma_obs=[0.1, 0.1, 0.1])
    with pytest.raises(smcd.InvalidParameterError, match="ess_threshold"):
        smcd.SmcdFilter(model, ess_threshold=2.0)
    with pytest.raises(smcd.InvalidParameterError, match="resampling"):
        smcd.SmcdFilter(model, resampling="greedy")
    with pytest.raises(TypeError):
        smcd.SmcdFilter(model, 10)  # keyword-only


def test_wrong_dtypes_are_type_errors(model):
    with pytest.raises(smcd.DtypeError, match="complex"):
        model.forward(np.zeros(2, np.complex64))
    with pytest.raises(TypeError, match="got dtype <U1"):
        model.forward(np.array(["a", "b"]))
    with pytest.raises(smcd.DtypeError, match="bool"):
        model.forward(np.array([True, False]))  # bools are masks, not inputs
    f = smcd.SmcdFilter(model, n_particles=10)
    before = snapshot(f)
    with pytest.raises(smcd.DtypeError):
        f.step(np.zeros(2), np.array([object(), object()]))
    with pytest.raises(smcd.InvalidParameterError, match="0 or 1"):
        f.set_masks(np.full((10, 28), 0.5))
    with pytest.raises(smcd.InvalidParameterError, match="outside"):
        model.forward(np.zeros(2), mask=np.full(28, 1.5))
    assert_same(before, snapshot(f))


def test_nan_observation_keeps_state(model):
    f = smcd.SmcdFilter(model, n_particles=200, flip_prob=0.05, sigma_obs=0.2, seed=4)
    twin = smcd.SmcdFilter(model, n_particles=200, flip_prob=0.05, sigma_obs=0.2, seed=4)
    rng = np.random.default_rng(1)
    for _ in range(3):
        x, z = rng.standard_normal(2), rng.standard_normal(2)
        f.step(x, z)
        twin.step(x, z)
    before = snapshot(f)
    with pytest.raises(smcd.NonFiniteError, match="observation"):
        f.step(np.zeros(2), np.array([0.0, np.nan]))
    with pytest.raises(smcd.NonFiniteError, match="input"):
        f.step(np.array([np.inf, 0.0]), np.zeros(2))
    with pytest.raises(smcd.ShapeError):
        f.step(np.zeros(2), np.zeros(5))
    xs, zs = rng.standard_normal((6, 2)), rng.standard_normal((6, 2))
    zs[4, 1] = np.nan
    # Row 4, column 1 of the (6, 2) observations: flat index 9, found before any step.
    with pytest.raises(smcd.NonFiniteError, match=r"observations .*\(NaN\) at index 9"):
        f.run(xs, zs)
    with pytest.raises(smcd.NonFiniteError):
        f.predict(np.array([np.nan, 0.0]))
    assert_same(before, snapshot(f))
    # And the filter goes on exactly as one that never saw the bad input.
    x, z = rng.standard_normal(2), rng.standard_normal(2)
    assert f.step(x, z).ess == twin.step(x, z).ess
    assert_same(snapshot(f), snapshot(twin))


def test_degenerate_likelihoods_raise_and_keep_state():
    big = np.float32(3e38)
    w = [np.array([[big], [big]], np.float32), np.array([[1.0, -1.0]], np.float32)]
    b = [np.zeros(2, np.float32), np.zeros(1, np.float32)]
    model = smcd.MaskedMlp(w, b, dropout=0.5, mask_layers="last")
    f = smcd.SmcdFilter(model, n_particles=16, init="all_ones")
    before = snapshot(f)
    with pytest.raises(smcd.DegenerateWeightsError, match="non-finite likelihood"):
        f.step(np.array([10.0]), np.array([0.0]))  # inf - inf in every particle
    assert_same(before, snapshot(f))
    # Step 0 (x = 0.5) is fine, step 1 (x = 10) overflows: the run is undone.
    twin = smcd.SmcdFilter(model, n_particles=16, init="all_ones")
    with pytest.raises(
        smcd.DegenerateWeightsError, match=r"run undone: step 1 of 2 failed.*non-finite likelihood"
    ):
        f.run(np.array([[0.5], [10.0]]), np.array([[0.0], [0.0]]))
    assert_same(before, snapshot(f))
    assert f.steps == 0
    # And it goes on exactly as a filter that never saw the run.
    x, z = np.array([[0.5]]), np.array([[0.0]])
    np.testing.assert_array_equal(f.run(x, z), twin.run(x, z))
    assert_same(snapshot(f), snapshot(twin))


def test_bad_weights_files(tmp_path, model):
    good = model.to_bytes()
    path = tmp_path / "m.safetensors"
    path.write_bytes(good[: len(good) // 2])  # truncated
    with pytest.raises(smcd.WeightsFileError, match=r"m\.safetensors"):
        smcd.MaskedMlp.load(path)
    path.write_bytes(b"\x00" * 64)
    with pytest.raises(smcd.WeightsFileError):
        smcd.MaskedMlp.load(path)
    with pytest.raises(smcd.WeightsFileError):
        smcd.MaskedMlp.from_bytes(b"not a safetensors file")
    with pytest.raises(FileNotFoundError) as info:
        smcd.MaskedMlp.load(tmp_path / "missing.safetensors")
    assert info.value.filename == str(tmp_path / "missing.safetensors")

    st = pytest.importorskip("safetensors.numpy")
    tensors = st.load(good)
    meta = {
        "format": "smcd-mlp/1",
        "activation": "relu",
        "dropout": "0.5",
        "mask_layout": json.dumps([{"layer": 1, "width": 12}]),
    }
    bad_shape = dict(tensors, **{"layers.1.bias": np.zeros(11, np.float32)})
    with pytest.raises(smcd.WeightsFileError, match=r"layers\.1\.bias"):
        smcd.MaskedMlp.from_bytes(st.save(bad_shape, metadata=meta))
    with pytest.raises(smcd.WeightsFileError, match=r"layers\.2\.weight"):
        smcd.MaskedMlp.from_bytes(
            st.save({k: v for k, v in tensors.items() if k != "layers.2.weight"}, metadata=meta)
        )
    wrong_dtype = dict(
        tensors, **{"layers.0.weight": tensors["layers.0.weight"].astype(np.float64)}
    )
    with pytest.raises(smcd.WeightsFileError, match="dtype"):
        smcd.MaskedMlp.from_bytes(st.save(wrong_dtype, metadata=meta))
    with pytest.raises(smcd.WeightsFileError, match="format"):
        smcd.MaskedMlp.from_bytes(st.save(tensors, metadata=dict(meta, format="other/2")))
    with pytest.raises(smcd.WeightsFileError, match="__metadata__"):
        smcd.MaskedMlp.from_bytes(st.save(tensors))
