"""Sequential Monte Carlo Dropout: adapt a dropout-trained MLP online without gradients.

Train an ordinary MLP with dropout (in PyTorch or anything else), hand its weights to
:class:`MaskedMlp`, and let :class:`SmcdFilter` track a particle filter over its dropout
masks: each ``step(x, z)`` weights every mask by how well the masked network predicts the
observation ``z``, and ``predict(x)`` runs the network under the weighted mean (MMSE) mask.

>>> import numpy as np, smcd
>>> rng = np.random.default_rng(0)
>>> w = [rng.standard_normal((32, 2)), rng.standard_normal((2, 32)) / 6]
>>> b = [np.zeros(32), np.zeros(2)]
>>> model = smcd.MaskedMlp(w, b, dropout=0.5, mask_layers="last")
>>> f = smcd.SmcdFilter(model, n_particles=200, sigma_obs=0.05, seed=1)
>>> report = f.step(np.array([0.3, -0.1]), np.array([0.2, 0.1]))
>>> f.predict(np.array([0.3, -0.1])).shape
(2,)

The latent-variable baseline of the paper's appendix (LV+N) is here too: :class:`Vrnn`, a
variational recurrent network trained on the ELBO by :func:`train_vrnn`, run online by
:class:`VrnnAdapter` with its latent inferred from the observations.

Everything is float32 numpy in and out (other float and integer dtypes are converted
once); every call that computes releases the GIL. Errors derive from :class:`SmcdError`
(and from ``ValueError`` / ``TypeError`` where that is what they are).
"""

from smcd._smcd import (
    DegenerateWeightsError,
    DtypeError,
    EvalAdapter,
    GdAdapter,
    InvalidParameterError,
    MaskedMlp,
    NonFiniteError,
    ShapeError,
    SmcdError,
    SmcdFilter,
    StepReport,
    TrainReport,
    Vrnn,
    VrnnAdapter,
    VrnnTrainReport,
    WeightsFileError,
    __version__,
    evaluate_mse,
    evaluate_vrnn,
    init_mlp,
    train_multitask,
    train_reptile,
    train_vrnn,
)

__all__ = [
    "DegenerateWeightsError",
    "DtypeError",
    "EvalAdapter",
    "GdAdapter",
    "InvalidParameterError",
    "MaskedMlp",
    "NonFiniteError",
    "ShapeError",
    "SmcdError",
    "SmcdFilter",
    "StepReport",
    "TrainReport",
    "Vrnn",
    "VrnnAdapter",
    "VrnnTrainReport",
    "WeightsFileError",
    "__version__",
    "evaluate_mse",
    "evaluate_vrnn",
    "init_mlp",
    "train_multitask",
    "train_reptile",
    "train_vrnn",
]
