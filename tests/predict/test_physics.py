"""The DDE residual and the composite loss of the PiLSTM (paper eq 11, 15-17)."""

import numpy as np
import pytest
import torch

from delaycomp.predict.conventional import ConventionalPredictor
from delaycomp.predict.physics import dde_rhs, physics_residual, pilstm_loss
from delaycomp.signals import Sample


def test_rhs_by_hand():
    # dx + beta (x - xp) + alpha (dx - dxp) = 0.2 + 2 * 0.5 + 0.5 * 0.1
    assert dde_rhs(1.0, 0.5, 0.2, 0.1, alpha=0.5, beta=2.0) == pytest.approx(1.25)


def test_residual_zero_on_a_hand_built_eq11_trajectory():
    # Exact in binary: dt = 1/8, F = 1.25 (above), so one step moves x_p by 0.15625.
    features = np.array([[1.0, 0.5, 0.2, 0.1]])
    assert physics_residual(np.array([0.15625]), np.array([0.0]), 0.125, features, 0.5, 2.0) == 0


def test_residual_zero_along_a_discretised_eq11_trajectory():
    rng = np.random.default_rng(0)
    dt, alpha, beta = 0.1, 0.57, 1.12
    features = rng.normal(size=(40, 4))
    x_p = np.empty(41)
    x_p[0] = 0.3
    for k, (x, xp, dx, dxp) in enumerate(features):
        x_p[k + 1] = x_p[k] + dt * (dx + beta * (x - xp) + alpha * (dx - dxp))
    residual = physics_residual(x_p[1:], x_p[:-1], dt, features, alpha, beta)
    np.testing.assert_allclose(residual, 0.0, atol=1e-12)
    # Any other trajectory has a residual: shift one point by 0.01 -> +-0.01 / dt.
    x_p[20] += 0.01
    residual = physics_residual(x_p[1:], x_p[:-1], dt, features, alpha, beta)
    np.testing.assert_allclose(residual[[19, 20]], [0.1, -0.1], atol=1e-9)


def test_conventional_predictor_satisfies_the_residual_with_its_own_features():
    # The alignment the training relies on: output at tick k and features of tick k.
    conv = ConventionalPredictor("x_mv")
    dt, lag = 0.1, 13
    t = dt * np.arange(200)
    x = 0.05 * np.sin(0.7 * t) + 0.02 * np.sin(2.3 * t)
    outputs, feats = [], []
    for k in range(len(t)):
        sample = None if k < lag else Sample(k - lag, x[k - lag], t[k - lag], t[k])
        outputs.append(conv.step(t[k], sample))
        feats.append(conv.features)
    outputs, feats = np.array(outputs[lag + 1:]), np.array(feats[lag + 1:])
    residual = physics_residual(outputs[1:], outputs[:-1], dt, feats[1:], conv.alpha, conv.beta)
    np.testing.assert_allclose(residual, 0.0, atol=1e-10)


def test_loss_by_hand_and_lambda_zero_is_mae():
    pred, target = np.array([1.0, 2.0, 3.0]), np.array([1.5, 2.0, 2.0])
    residual = np.array([1.0, 2.0])
    total, mae, mse = pilstm_loss(pred, target, residual, lam=0.1)
    assert (mae, mse) == pytest.approx((0.5, 2.5))
    assert total == pytest.approx(0.5 + 0.1 * 2.5)
    total0, mae0, _ = pilstm_loss(pred, target, residual, lam=0.0)
    assert total0 == mae0 == pytest.approx(np.mean(np.abs(pred - target)))


def test_loss_on_tensors_is_differentiable():
    pred = torch.tensor([1.0, 2.0], requires_grad=True)
    residual = pred * 2.0
    total, _, _ = pilstm_loss(pred, torch.tensor([0.0, 3.0]), residual, lam=1.0)
    total.backward()
    # d/dp [ (|p1| + |p2 - 3|)/2 + mean(4 p^2) ] = [0.5 + 4 p1, -0.5 + 4 p2]
    np.testing.assert_allclose(pred.grad.numpy(), [4.5, 7.5])


def _own_dde_trajectory(x, lag, dt, alpha, beta, x_p0=0.3):
    """x_p of eq 11 with its own delayed prediction: x_p[k] = x_p[k-1] + dt F_k, where F_k reads
    x, x_p and their backward differences at the delayed tick k - lag."""
    x_p = np.full(len(x), x_p0)
    for k in range(lag + 1, len(x)):
        j = k - lag
        rhs = dde_rhs(x[j], x_p[j], (x[j] - x[j - 1]) / dt, (x_p[j] - x_p[j - 1]) / dt,
                      alpha, beta)
        x_p[k] = x_p[k - 1] + dt * rhs
    return x_p


def _own_residual(x, x_p, lag, dt, alpha, beta):
    """The "own" form's residual at ticks lag + 1 .. N - 1; the features' x_p columns hold
    garbage (the own form must not read them)."""
    k = np.arange(lag + 1, len(x))
    j = k - lag
    garbage = np.full(len(k), 1e3)
    features = np.stack([x[j], garbage, (x[j] - x[j - 1]) / dt, garbage], axis=-1)
    return physics_residual(x_p[k], x_p[k - 1], dt, features, alpha, beta,
                            xp_delayed=x_p[j], dxp_delayed=(x_p[j] - x_p[j - 1]) / dt)


def test_own_form_residual_is_zero_on_a_trajectory_of_the_dde():
    dt, lag, alpha, beta = 0.1, 3, 0.5, 2.0
    t = dt * np.arange(60)
    x = 0.05 * np.sin(0.7 * t) + 0.01 * t
    x_p = _own_dde_trajectory(x, lag, dt, alpha, beta)
    np.testing.assert_allclose(_own_residual(x, x_p, lag, dt, alpha, beta), 0.0, atol=1e-12)


def test_own_form_residual_of_a_perturbed_trajectory_by_hand():
    # Raise x_p at tick k0 by e = 0.01. Left-hand side (x_p[k] - x_p[k-1]) / dt: +e/dt at k0,
    # -e/dt at k0 + 1. F at k0 + lag reads x_p(t-T) = x_p[k0] + e and dx_p/dt(t-T) + e/dt, so
    # F changes by -beta e - alpha e/dt and the residual by +beta e + alpha e/dt = 0.02 + 0.05;
    # at k0 + lag + 1 dx_p/dt(t-T) drops by e/dt: residual -alpha e/dt = -0.05.
    dt, lag, alpha, beta, e, k0 = 0.1, 3, 0.5, 2.0, 0.01, 20
    t = dt * np.arange(60)
    x = 0.05 * np.sin(0.7 * t) + 0.01 * t
    x_p = _own_dde_trajectory(x, lag, dt, alpha, beta)
    x_p[k0] += e
    residual = _own_residual(x, x_p, lag, dt, alpha, beta)
    expected = np.zeros(len(residual))
    at = np.array([k0, k0 + 1, k0 + lag, k0 + lag + 1]) - (lag + 1)
    expected[at] = [e / dt, -e / dt, beta * e + alpha * e / dt, -alpha * e / dt]
    np.testing.assert_allclose(residual, expected, atol=1e-9)


def test_own_form_needs_both_delayed_quantities():
    with pytest.raises(ValueError, match="both"):
        physics_residual(1.0, 0.0, 0.1, np.zeros(4), 0.5, 2.0, xp_delayed=1.0)
