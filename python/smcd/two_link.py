"""The planar two-link arm of the paper's experiments (``smcd-sim``), for Python.

- :func:`end_effector`, :func:`jacobian`: forward kinematics ``[l1 cos q1 + l2 cos(q1 + q2),
  l1 sin q1 + l2 sin(q1 + q2)]`` and its Jacobian, vectorised over rows of ``q``;
- :func:`babbling`: a motor-babbling training set ``(x, y, task_offsets)`` for
  :func:`smcd.train_multitask` / :func:`smcd.train_reptile`;
- :func:`heldout_trajectory`: one held-out arm and trajectory;
- :func:`lookahead_grid`, :func:`control_experiment`: the two experiment protocols, run on
  a multi-task model (M) and a Reptile model (R) with the GIL released; the look-ahead
  grid also runs the latent-variable baseline LV+N when given a :class:`smcd.Vrnn`
  (``lv=``).

Angles in radians, lengths in metres.
"""

from smcd._smcd import _two_link_babbling as babbling
from smcd._smcd import _two_link_control_experiment as control_experiment
from smcd._smcd import (
    _two_link_control_methods,
    _two_link_latent_variable_method,
    _two_link_lookahead_methods,
)
from smcd._smcd import _two_link_end_effector as end_effector
from smcd._smcd import _two_link_heldout_trajectory as heldout_trajectory
from smcd._smcd import _two_link_jacobian as jacobian
from smcd._smcd import _two_link_lookahead_grid as lookahead_grid

#: Labels of :func:`lookahead_grid`, in order (``("M+S", "M+N", "M+G", "R+S", "R+N",
#: "R+G")``, from ``smcd-sim``'s method registry).
LOOKAHEAD_METHODS: tuple[str, ...] = _two_link_lookahead_methods
#: Label of the latent-variable baseline (``"LV+N"``), which :func:`lookahead_grid` adds
#: after :data:`LOOKAHEAD_METHODS` when given ``lv``.
LATENT_VARIABLE_METHOD: str = _two_link_latent_variable_method
#: Labels of :func:`control_experiment`, in order (``("Oracle", "Oracle+PF", "M+None",
#: "M+GD", "M+SMCD", "R+None", "R+GD", "R+SMCD")``).
CONTROL_METHODS: tuple[str, ...] = _two_link_control_methods

__all__ = [
    "CONTROL_METHODS",
    "LATENT_VARIABLE_METHOD",
    "LOOKAHEAD_METHODS",
    "babbling",
    "control_experiment",
    "end_effector",
    "heldout_trajectory",
    "jacobian",
    "lookahead_grid",
]
