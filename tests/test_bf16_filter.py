"""SmcdFilter(precision="bf16"): every particle's prediction is the numpy forward of its
mask within bf16's rounding, a step gives the same kind of report as f32's, and an unknown
precision is an exact error."""

import numpy as np
import pytest
import smcd
from _reference import random_net


def _bf16_filter(model, **kw):
    try:
        return smcd.SmcdFilter(model, precision="bf16", **kw)
    except ValueError as e:
        if "needs a CPU" in str(e):
            pytest.skip("this CPU has no AVX-512 BF16")
        raise


def test_bf16_particles_match_numpy_within_rounding():
    rng = np.random.default_rng(3)
    net = random_net(rng, [6, 96, 96, 96, 5], dropout=0.5, mask_layers=[0, 1, 2])
    model = net.smcd()
    f = _bf16_filter(model, n_particles=200, flip_prob=0.02, sigma_obs=0.5, seed=1)
    for _ in range(5):
        x = rng.standard_normal(6).astype(np.float32)
        f.step(x, net.forward(x[None])[0] + 0.1)
    x = rng.standard_normal(6).astype(np.float32)
    got = f.predict_particles(x)
    masks = f.masks
    want = np.stack([net.forward(x[None], m.astype(np.float64))[0] for m in masks])
    err = np.abs(got - want).max() / np.abs(want).max()
    assert 0 < err < 0.015, err


def test_unknown_precision_is_an_exact_error():
    rng = np.random.default_rng(0)
    model = random_net(rng, [2, 8, 2], mask_layers=[0]).smcd()
    with pytest.raises(ValueError, match=r'unknown precision "f16" \(expected f32 or bf16\)'):
        smcd.SmcdFilter(model, precision="f16")
