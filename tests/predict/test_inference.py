"""The run-time network path computes the torch network's outputs (float32 round-off)."""

import numpy as np
import pytest
import torch

from delaycomp.predict.inference import WindowNetwork, load_network, tanh_f32
from delaycomp.predict.networks import RecurrentPredictorNet

torch.set_num_threads(1)


def test_rational_tanh_is_float32_accurate():
    x = np.concatenate([np.linspace(-12.0, 12.0, 20001), [0.0, 1e-30, -1e-6, 40.0, -1e9]])
    got = np.array([tanh_f32(np.float32(v)) for v in x.astype(np.float32)], dtype=np.float64)
    want = np.tanh(x.astype(np.float32).astype(np.float64))
    assert np.abs(got - want).max() <= 3e-7  # a few float32 ulp
    assert np.all(np.abs(got) <= 1.0)


@pytest.mark.parametrize("cell, activation, depth, sizes", [
    ("lstm", "tanh", 2, (40, 24)), ("gru", "relu", 3, (40, 24)), ("lstm_gru", "tanh", 4, (40, 24)),
    ("lstm", "tanh", 2, (118, 162)),  # x_mv's Table I sizes
])
def test_matches_torch_within_1e_5(cell, activation, depth, sizes):
    torch.manual_seed(0)
    model = RecurrentPredictorNet(dense_units=sizes[0], depth=depth, units=sizes[1], cell=cell,
                                  activation=activation).eval()
    network = WindowNetwork(model)
    rng = np.random.default_rng(0)
    for n_batch, window in [(1, 50), (7, 50), (3, 12)]:
        x = rng.normal(0.0, 1.5, size=(n_batch, window, 4)).astype(np.float32)
        with torch.inference_mode():
            want = model(torch.from_numpy(x))[:, -1].numpy()
        got = network(x)
        assert got.shape == (n_batch,) and got.dtype == np.float32
        scale = max(1.0, float(np.abs(want).max()))
        assert np.abs(got - want).max() <= 1e-5 * scale
        # A window's output does not depend on the other windows of its call.
        np.testing.assert_array_equal(network(x[:2])[:1], got[:1])


def test_windows_of_one_episode_share_its_rows():
    """Stepping E episodes' W windows on one feature row per episode equals giving each window
    that row itself; a cleared window starts from the zero state again."""
    torch.manual_seed(1)
    model = RecurrentPredictorNet(dense_units=8, depth=2, units=6, cell="lstm_gru").eval()
    network = WindowNetwork(model)
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(10, 3, 4)).astype(np.float32)  # 10 steps of 3 episodes
    shared, alone = network.zero_state(3, 4), network.zero_state(12, 1)
    for t in range(10):
        if t == 6:
            network.clear(shared, np.array([1]), np.array([1]))
            network.clear(alone, np.array([5]), np.array([0]))
        y_shared = network.step(rows[t], shared)
        y_alone = network.step(np.repeat(rows[t], 4, axis=0), alone)
        # float32 round-off: BLAS sums differ with the number of rows in a call
        np.testing.assert_allclose(y_shared.ravel(), y_alone[:, 0], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(y_shared[1, 1], network(rows[6:, 1:2].transpose(1, 0, 2))[0],
                               rtol=1e-6, atol=1e-7)
    # An episode's numbers do not depend on the other episodes of the call.
    single = network.zero_state(1, 4)
    for t in range(10):
        if t == 6:
            network.clear(single, np.array([0]), np.array([1]))
        y_single = network.step(rows[t, 1:2], single)
    np.testing.assert_array_equal(y_single[0], y_shared[1])


@pytest.mark.parametrize("cell, sizes, n_episodes", [
    ("lstm", (32, 2, 32), 16), ("gru", (32, 2, 32), 7), ("lstm_gru", (32, 2, 32), 3),  # quick
    ("lstm", (118, 2, 162), 5), ("lstm", (174, 3, 92), 4), ("lstm", (151, 2, 188), 3),
    ("lstm", (207, 4, 75), 6), ("lstm_gru", (151, 2, 188), 2),  # Table I
])
def test_an_episode_s_windows_give_the_same_bits_in_a_batch(cell, sizes, n_episodes):
    """One product per layer for the 50 windows of all episodes: each episode's outputs are
    those of the episode stepped alone, bit for bit (MKL rounds a row the same whatever the
    number of rows in the call), at the quick and the Table I sizes."""
    torch.manual_seed(2)
    model = RecurrentPredictorNet(dense_units=sizes[0], depth=sizes[1], units=sizes[2],
                                  cell=cell).eval()
    network = WindowNetwork(model)
    rows = np.random.default_rng(2).normal(size=(4, n_episodes, 4)).astype(np.float32)
    batch, picked = network.zero_state(n_episodes, 50), network.zero_state(n_episodes, 50)
    alone = [network.zero_state(1, 50) for _ in range(n_episodes)]
    every = np.arange(n_episodes)
    for t in range(4):
        for state in (batch, picked):
            network.clear(state, every, np.full(n_episodes, t))
        y_batch = network.step(rows[t], batch)
        # The output of one window per episode alone: the same bits too.
        ending = (every + t) % 50
        np.testing.assert_array_equal(network.step(rows[t], picked, ending),
                                      y_batch[every, ending])
        for e, state in enumerate(alone):
            network.clear(state, np.array([0]), np.array([t]))
            np.testing.assert_array_equal(y_batch[e], network.step(rows[t, e:e + 1], state)[0])


def test_load_network_refuses_a_missing_checkpoint(tmp_path):
    from delaycomp.predict.training import CheckpointError

    with pytest.raises(CheckpointError, match="not found"):
        load_network(tmp_path / "x_mv", variable="x_mv", cell="lstm")
