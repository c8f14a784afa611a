"""The physics term of the PiLSTM loss (paper eq 11, 15b, 16, 17).

The conventional predictor (eq 11) is a first-order delay differential equation (DDE)

.. math::

    \\dot x_p(t) = \\mathcal F = \\dot x(t-T) + \\beta [x(t-T) - x_p(t-T)]
                 + \\alpha [\\dot x(t-T) - \\dot x_p(t-T)],

whose right-hand side uses only quantities known at time ``t``: the delayed measurement, the
predictor's own output for that instant and the two derivatives, approximated from past samples
(paper eq 15b, "a method to approximate the temporal derivative of past states"). These four
quantities are exactly the network's input features, in the order :data:`FEATURE_NAMES` of
the conventional predictor.

The physics loss (eq 16) asks the network's predicted derivative to follow ``F``. The paper
leaves the differential operator ``D`` open; here it is the backward difference of the network's
outputs at the last two steps of a window, ``(y[n-1] - y[n-2]) / dt`` with ``dt = 0.1 s``: the
predicted derivative at the target's tick ``t``. The collocation points (``M`` of eq 16) are the
training windows themselves: one residual per window, with ``F`` built from the conventional
predictor's features *at the target's tick* (eq 16 evaluates ``F(t_j, x(psi(t_j)), ...)`` at the
time of the prediction; for a target one tick after the window, eq 13, that row is data for the
constraint, not a network input). The conventional predictor's own update
``x_p(t_k) = x_p(t_{k-1}) + dt F(features_k)`` makes this residual exactly zero on its own
trajectory, so the constraint says "move like eq 11 moves" and the data term says where to be.

Two forms of ``F`` (training option ``physics`` of ``configs/pilstm.toml``):

- ``"conv"`` (default, the form above): ``x_p(t-T)`` and ``dx_p/dt(t-T)`` are the conventional
  predictor's, read from the feature row. ``F`` is then a fixed function of the inputs and the
  constraint is "the network's rate equals eq 11's rate".
- ``"own"``: the paper's ``x_p`` read as the *model's* output (eq 16 constrains "the predicted
  trajectory" of the network, and eq 11 is a DDE in ``x_p``, so the delayed prediction inside
  ``F`` is the same function as the one differentiated on the left). ``x_p(t-T)`` is the
  network's prediction for the delayed instant ``s_n = t - T`` (send time of the newest
  sample, column ``t_sent_s`` of the data set), i.e. its output over the window of rows
  ending at tick ``s_n``, the value the run-time predictor returned at ``s_n``; ``dx_p/dt(t-T)``
  is the backward difference over the same interval ``[s_{n-1}, s_n]`` as eq 15b's
  ``dx/dt(t-T)``, of the outputs of that window at its last step and ``(s_n - s_{n-1}) / dt``
  steps before it (the same "outputs of one window at two steps" difference as the left-hand
  side). This needs a second forward pass on the delayed window, and gradients flow through
  both passes: the constraint couples the prediction now with the prediction made ``T`` ago,
  like the DDE. A second pass was preferred to reading an earlier output of the same window:
  that output has seen ``T / dt`` fewer rows than the run-time predictor had at ``s_n`` and is
  not trained by the data term (only the last step is), so it is not the model's prediction.
  The varying delay is handled per window (``T`` and the interval are read from the send
  times); windows whose delayed window does not lie inside the run and segment (the first
  ``T / dt`` of each) are left out of the physics mean (:class:`~delaycomp.data.datasets.
  DelayedWindows`).

All functions are elementwise and array-agnostic: they accept numpy arrays or torch tensors.
"""

from __future__ import annotations

from typing import Any

from delaycomp.predict.conventional import FEATURE_NAMES, eq11_rhs

__all__ = ["FEATURE_NAMES", "PHYSICS_FORMS", "dde_rhs", "physics_residual", "pilstm_loss"]

PHYSICS_FORMS = ("conv", "own")
"""Where ``F``'s ``x_p(t-T)``, ``dx_p/dt(t-T)`` come from: the conventional predictor's features
(``conv``) or the network's own delayed predictions (``own``); module docstring."""

dde_rhs = eq11_rhs
"""Right-hand side ``F`` of eq 11 (= eq 15b): ``dde_rhs(x_del, xp_del, dx_del, dxp_del, alpha,
beta) = dx_del + beta (x_del - xp_del) + alpha (dx_del - dxp_del)``, the predictor's rate of
change in ``[x]/s`` from ``x(t-T)``, ``x_p(t-T)`` in ``[x]``, ``dx/dt(t-T)``, ``dx_p/dt(t-T)`` in
``[x]/s``, ``alpha`` dimensionless and ``beta`` in 1/s. The same function the conventional
predictor integrates (:func:`delaycomp.predict.conventional.eq11_rhs`)."""


def physics_residual(
    pred_now: Any, pred_prev: Any, dt: float, features_now: Any, alpha: float, beta: float,
    *, xp_delayed: Any = None, dxp_delayed: Any = None,
) -> Any:
    """DDE residual of consecutive predictions: ``(pred_now - pred_prev) / dt - F``.

    Everything is in physical units: denormalise network outputs and features first.
    ``xp_delayed``, ``dxp_delayed`` (the ``"own"`` form) replace the features' ``x_p(t-T)``
    and ``dx_p/dt(t-T)`` in ``F``; ``x(t-T)`` and ``dx/dt(t-T)`` always come from the features.

    Parameters
    ----------
    pred_now, pred_prev : array_like
        Predictions of the variable at two consecutive 10 Hz ticks ``t`` and ``t - dt``,
        ``[x]``, any shape ``S``.
    dt : float
        Tick period, s (0.1 s).
    features_now : array_like
        The conventional predictor's features at tick ``t``, shape ``S + (4,)`` in
        :data:`FEATURE_NAMES` order.
    alpha, beta : float
        Gains of eq 11 (those of the conventional predictor that produced the ``x_p`` feature).
    xp_delayed, dxp_delayed : array_like, optional
        The network's own ``x_p(t-T)`` in ``[x]`` and ``dx_p/dt(t-T)`` in ``[x]/s``, shape
        ``S`` (both or neither).

    Returns
    -------
    array_like
        Residual, shape ``S``, ``[x]/s``.
    """
    f = features_now
    if (xp_delayed is None) != (dxp_delayed is None):
        raise ValueError("give both xp_delayed and dxp_delayed, or neither")
    xp, dxp = (f[..., 1], f[..., 3]) if xp_delayed is None else (xp_delayed, dxp_delayed)
    rhs = dde_rhs(f[..., 0], xp, f[..., 2], dxp, alpha, beta)
    return (pred_now - pred_prev) / dt - rhs


def pilstm_loss(pred: Any, target: Any, residual: Any, lam: float) -> tuple[Any, Any, Any]:
    """Composite loss of eq 17: ``L = MAE(pred, target) + lam * mean(residual**2)``.

    Parameters
    ----------
    pred, target : array_like
        Predictions and targets, same shape (normalised units in training).
    residual : array_like
        DDE residuals at the collocation points (see :func:`physics_residual`), in the units the
        weight ``lam`` refers to.
    lam : float
        Physics weight ``lambda`` of eq 17, >= 0.

    Returns
    -------
    total, data_mae, physics_mse : array_like
        Scalars: eq 17, eq 15 and eq 16.
    """
    data_mae = abs(pred - target).mean()
    physics_mse = (residual**2).mean()
    return data_mae + lam * physics_mse, data_mae, physics_mse
