"""robust-pilstm: the PiLSTM combined with the delayed value by its own online scores."""

import numpy as np
import pytest

from delaycomp.predict.base import make_batch_predictor, make_predictor
from delaycomp.predict.combination import CombinedPredictor
from delaycomp.predict.learned import LearnedPredictor
from delaycomp.sim.replay import replay
from tests.predict.checkpoints import write_models

T = np.arange(0.0, 120.0, 0.1)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    # Random-weight LSTMs with unit normalisation: an untrained network, a bad predictor.
    return write_models(tmp_path_factory.mktemp("models"))


def test_every_variable_runs_the_pilstm_inside_the_combination(models):
    for variable in ("x_mv", "x_mw", "f_ev", "f_ew"):
        predictor = make_predictor("robust-pilstm", variable, models=models).inner
        assert isinstance(predictor, CombinedPredictor)
        assert isinstance(predictor.inner, LearnedPredictor)


def test_an_untrained_network_falls_back_to_the_delayed_value(models):
    # A slow command: holding it 1.25 s costs little, the random network's output a lot.
    signal = 0.05 + 0.01 * np.sin(0.2 * T)
    robust = replay(T, signal, "x_mw", "1.25", make_predictor("robust-pilstm", "x_mw",
                                                              models=models), seed=0)
    net = replay(T, signal, "x_mw", "1.25", make_predictor("pilstm", "x_mw", models=models),
                 seed=0)
    late = slice(len(T) - 200, None)

    def rms(x):
        return float(np.sqrt(np.mean((x[late] - signal[late]) ** 2)))

    assert rms(net.predicted) > 5 * rms(net.delayed)  # the network alone: much worse
    assert rms(robust.predicted) < 1.1 * rms(robust.delayed)  # combined: about the hold


def test_batch_equals_one_episode_each(models):
    # Streams with loss, reordering, an outage and resets (the batch tests' harness).
    from tests.predict.test_batch import TICKS, run_both, sample_streams

    batch = make_batch_predictor("robust-pilstm", "f_ev", 3, models=models)
    singles = [make_predictor("robust-pilstm", "f_ev", models=models) for _ in range(3)]
    got, want, _ = run_both(batch, singles, sample_streams(2, 3, TICKS), resets=[(40, 2)])
    np.testing.assert_array_equal(got, want)


def test_models_are_required():
    with pytest.raises(ValueError, match="needs models=DIR"):
        make_predictor("robust-pilstm", "x_mv")


def test_the_combination_of_one_steps_the_learned_batch_with_the_same_numbers(models):
    # CombinedPredictor steps the LearnedPredictor's batch of one directly (its step_arrays);
    # the same numbers as through the per-episode predictor (PredictorBatch, its step).
    from delaycomp.predict.batch import PredictorBatch
    from delaycomp.predict.combination import CombinationBatch
    from tests.predict.test_batch import TICKS, run_both, sample_streams

    through = CombinationBatch(PredictorBatch([LearnedPredictor("f_ev", models)]))
    direct = CombinedPredictor(LearnedPredictor("f_ev", models))
    assert direct._batch.inner is direct.inner.batch_of_one
    got, want, _ = run_both(through, [direct], sample_streams(3, 1, TICKS), resets=[(40, 0)])
    np.testing.assert_array_equal(got, want)
