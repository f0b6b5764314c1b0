"""MaskedMlp.from_torch: a converted module computes what the module computes, in eval mode and
in train mode under the dropout masks torch drew (captured with forward hooks)."""

import numpy as np
import pytest
import smcd

torch = pytest.importorskip("torch")
nn = torch.nn


def modules():
    torch.manual_seed(0)
    yield (
        "last",
        nn.Sequential(
            nn.Linear(2, 32),
            nn.ReLU(),
            nn.Linear(32, 24),
            nn.ReLU(),
            nn.Dropout(0.5),
            nn.Linear(24, 2),
        ),
    )
    yield (
        "all",
        nn.Sequential(
            nn.Linear(3, 20),
            nn.ReLU(),
            nn.Dropout(0.25),
            nn.Linear(20, 16),
            nn.ReLU(),
            nn.Dropout(0.25),
            nn.Linear(16, 2),
        ),
    )
    yield (
        "tanh-first",
        nn.Sequential(
            nn.Linear(2, 16),
            nn.Tanh(),
            nn.Dropout(0.1),
            nn.Linear(16, 16),
            nn.Tanh(),
            nn.Linear(16, 3),
        ),
    )
    yield (
        "elu-nested",
        nn.Sequential(
            nn.Sequential(nn.Linear(4, 12, bias=False), nn.ELU()),
            nn.Identity(),
            nn.Sequential(nn.Linear(12, 12), nn.ELU(), nn.Dropout(0.3)),
            nn.Linear(12, 2),
        ),
    )


EXPECTED_LAYERS = {"last": [1], "all": [0, 1], "tanh-first": [0], "elu-nested": [1]}


def capture_masks(module):
    """Register hooks that record, per Dropout, m such that out = in * m / (1 - p)."""
    captured = []

    def hook(mod, inputs, output):
        (inp,) = inputs
        # Where the input is 0 the mask does not matter; call it 1.
        captured.append(((output != 0) | (inp == 0)).float())

    handles = [m.register_forward_hook(hook) for m in module.modules() if isinstance(m, nn.Dropout)]
    return captured, handles


@pytest.mark.parametrize(
    "name,module", list(modules()), ids=lambda v: v if isinstance(v, str) else ""
)
def test_module_converts_and_matches(name, module):
    model = smcd.MaskedMlp.from_torch(module)
    assert model.mask_layers == EXPECTED_LAYERS[name]
    dropouts = [m.p for m in module.modules() if isinstance(m, nn.Dropout)]
    assert model.dropout == pytest.approx(dropouts[0])
    n_in = model.n_in
    x = torch.randn(64, n_in)

    module.eval()
    with torch.no_grad():
        expected = module(x).numpy()
    np.testing.assert_allclose(model.forward(x.numpy()), expected, rtol=1e-5, atol=1e-5)

    module.train()
    captured, handles = capture_masks(module)
    try:
        with torch.no_grad():
            expected = module(x).numpy()
    finally:
        for h in handles:
            h.remove()
    mask = torch.cat(captured, dim=1).numpy()
    assert mask.shape == (64, model.mask_dim)
    assert 0 < mask.mean() < 1  # torch really dropped units
    np.testing.assert_allclose(model.forward(x.numpy(), mask=mask), expected, rtol=1e-5, atol=1e-5)


def test_state_dict_needs_layout_and_matches():
    torch.manual_seed(1)
    module = nn.Sequential(
        nn.Linear(2, 16), nn.ReLU(), nn.Linear(16, 16), nn.ReLU(), nn.Dropout(0.5), nn.Linear(16, 2)
    )
    state = module.state_dict()
    assert list(state) == ["0.weight", "0.bias", "2.weight", "2.bias", "5.weight", "5.bias"]
    with pytest.raises(smcd.InvalidParameterError, match="mask_layers"):
        smcd.MaskedMlp.from_torch(state)
    model = smcd.MaskedMlp.from_torch(state, mask_layers="last", dropout=0.5)
    assert model == smcd.MaskedMlp.from_torch(module)
    module.eval()
    x = torch.randn(10, 2)
    with torch.no_grad():
        np.testing.assert_allclose(
            model.forward(x.numpy()), module(x).numpy(), rtol=1e-5, atol=1e-5
        )
    # A state dict of numpy arrays (e.g. from safetensors.numpy) needs no torch tensors.
    as_numpy = {k: v.numpy() for k, v in state.items()}
    assert smcd.MaskedMlp.from_torch(as_numpy, mask_layers=[1], dropout=0.5) == model
    # Keys are ordered by index, not by insertion.
    shuffled = dict(reversed(list(state.items())))
    assert smcd.MaskedMlp.from_torch(shuffled, mask_layers=[1], dropout=0.5) == model


def test_explicit_layout_overrides_module():
    module = nn.Sequential(nn.Linear(2, 8), nn.ReLU(), nn.Linear(8, 8), nn.ReLU(), nn.Linear(8, 1))
    with pytest.raises(smcd.InvalidParameterError, match="no Dropout"):
        smcd.MaskedMlp.from_torch(module)
    model = smcd.MaskedMlp.from_torch(module, mask_layers="all", dropout=0.2)
    assert model.mask_layers == [0, 1] and model.dropout == pytest.approx(0.2)


@pytest.mark.parametrize(
    "module,match",
    [
        (
            lambda: nn.Sequential(nn.Linear(2, 8), nn.Dropout(0.5), nn.ReLU(), nn.Linear(8, 2)),
            "must directly follow",
        ),
        (
            lambda: nn.Sequential(nn.Linear(2, 8), nn.ReLU(), nn.Linear(8, 2), nn.ReLU()),
            "end with a Linear",
        ),
        (
            lambda: nn.Sequential(nn.Linear(2, 8), nn.BatchNorm1d(8), nn.Linear(8, 2)),
            "unsupported module",
        ),
        (
            lambda: nn.Sequential(
                nn.Linear(2, 8),
                nn.ReLU(),
                nn.Dropout(0.5),
                nn.Linear(8, 8),
                nn.Tanh(),
                nn.Linear(8, 2),
            ),
            "one activation",
        ),
        (lambda: nn.Sequential(nn.Linear(2, 8), nn.Linear(8, 2)), "no activation between"),
    ],
)
def test_unsupported_modules_are_rejected(module, match):
    with pytest.raises(smcd.InvalidParameterError, match=match):
        smcd.MaskedMlp.from_torch(module())


def test_non_sequential_is_a_type_error():
    with pytest.raises(TypeError, match=r"nn\.Sequential"):
        smcd.MaskedMlp.from_torch(nn.Linear(2, 2))
