"""Training loop, early stopping, determinism, profiles and checkpoints of learned predictors."""

import contextlib
import csv
import hashlib
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from delaycomp.config import ConfigError
from delaycomp.data.datasets import DatasetSpec, SourceSpec, build_dataset, synthetic_logs
from delaycomp.predict import training
from delaycomp.predict.training import (
    HISTORY_COLUMNS,
    CheckpointError,
    TrainingProfile,
    VariableHyperparameters,
    load_checkpoint,
    load_profile,
    save_checkpoint,
    train,
    write_history,
)
from delaycomp.predict.weights import HEADER_FIELDS

torch.set_num_threads(1)

TINY = VariableHyperparameters(learning_rate=0.01, dense_units=12, depth=1, units=12,
                               clip_threshold=1.0)


def profile(**changes) -> TrainingProfile:
    base = dict(epochs=40, batch_size=32, patience=100, lam=0.0, threads=1, seed=0, window=10,
                horizon=1, variables={"x_mv": TINY, "f_ev": TINY})
    return TrainingProfile(**(base | changes))


@pytest.fixture(scope="module")
def dataset():
    spec = DatasetSpec(
        train=(SourceSpec(operator="1", track="A", start_s=3.0, duration_s=20.0),),
        tests=(SourceSpec(operator="4", track="C", start_s=5.0, duration_s=5.0),),
    )
    return build_dataset(spec, synthetic_logs(spec), "1.25")


@pytest.fixture(scope="module")
def trained(dataset):
    return train(dataset, "x_mv", profile(), progress=False)


def predict(model, dataset, meta, segment="test1"):
    w = dataset.windows(meta.variable, segment, meta.window, meta.horizon)
    x = torch.from_numpy(meta.normalisation.features(w.features)).float()
    with torch.no_grad():
        return model(x)


def test_tiny_model_overfits_tiny_data(trained):
    mae = trained.history["train_data_mae"]
    assert mae[-1] < 0.15 * mae[0]
    assert trained.meta.epochs_run == 40


def test_lambda_zero_loss_is_the_data_mae(trained):
    assert trained.history["train_loss"] == trained.history["train_data_mae"]
    assert all(p > 0 for p in trained.history["train_physics_mse"])  # logged, not weighted


def test_physics_term_pulls_the_rate_towards_eq11(dataset, trained):
    physics = train(dataset, "x_mv", profile(lam=10.0), progress=False)
    assert physics.history["train_physics_mse"][-1] < 0.2 * trained.history["train_physics_mse"][-1]
    assert physics.meta.training.lam == 10.0


def test_training_is_deterministic(dataset, trained):
    again = train(dataset, "x_mv", profile(), progress=False)
    for name in HISTORY_COLUMNS[:-1]:  # wall time aside
        assert again.history[name] == trained.history[name]
    for key, value in trained.model.state_dict().items():
        assert torch.equal(again.model.state_dict()[key], value)


def test_early_stopping_restores_the_best_epoch(dataset):
    result = train(dataset, "f_ev", profile(epochs=60, patience=3), progress=False)
    meta, val = result.meta, result.history["val_loss"]
    assert meta.epochs_run == meta.best_epoch + 3 < 60
    assert meta.best_val_loss == min(val) == val[meta.best_epoch - 1]
    w = dataset.windows("f_ev", "val", meta.window, meta.horizon)
    pred = predict(result.model, dataset, meta, "val").numpy()[:, -1]
    rmse = np.sqrt(np.mean((pred - meta.normalisation.target(w.target)) ** 2))
    assert rmse == pytest.approx(meta.best_val_loss, rel=1e-5)


def test_threads_and_determinism_flags_are_restored(dataset):
    torch.set_num_threads(1)
    torch.utils.deterministic.fill_uninitialized_memory = True  # torch's default
    train(dataset, "x_mv", profile(epochs=1, threads=2), progress=False)
    assert torch.get_num_threads() == 1
    assert not torch.are_deterministic_algorithms_enabled()
    assert torch.utils.deterministic.fill_uninitialized_memory
    with training.torch_state(1):
        assert torch.are_deterministic_algorithms_enabled()
        assert not torch.utils.deterministic.fill_uninitialized_memory


@pytest.mark.parametrize("physics", ["conv", "own"])
@pytest.mark.parametrize(("cell", "depth"), [("lstm", 1), ("gru", 1), ("lstm_gru", 2)])
def test_weights_are_the_same_bits_as_with_uninitialised_memory_filled(dataset, monkeypatch,
                                                                       cell, depth, physics):
    """torch_state turns off deterministic mode's NaN fill of fresh tensors: no kernel that
    training uses reads memory it has not written (else the NaN would change the numbers)."""
    hyper = TINY.model_copy(update={"depth": depth})
    settings = profile(epochs=3, lam=0.1, physics=physics)
    plain = train(dataset, "x_mv", settings, cell=cell, hyperparameters=hyper, progress=False)

    state = training.torch_state

    @contextlib.contextmanager
    def filling(threads):
        with state(threads):
            torch.utils.deterministic.fill_uninitialized_memory = True
            yield

    monkeypatch.setattr(training, "torch_state", filling)
    filled = train(dataset, "x_mv", settings, cell=cell, hyperparameters=hyper, progress=False)
    for name in HISTORY_COLUMNS[:-1]:  # wall time aside
        assert filled.history[name] == plain.history[name]
    for key, value in plain.model.state_dict().items():
        assert torch.equal(filled.model.state_dict()[key], value)


def test_metadata_records_the_data_and_physics(dataset, trained):
    meta = trained.meta
    assert (meta.variable, meta.window, meta.horizon, meta.dt_s) == ("x_mv", 10, 1, 0.1)
    assert (meta.alpha, meta.beta) == (0.57, 1.12)
    assert meta.data_sha256 == dataset.manifest["sha256"]["x_mv"]
    assert meta.feature_order == ("x_delayed", "x_p_delayed", "dx_delayed", "dx_p_delayed")
    assert meta.architecture.cell == "lstm" and meta.hyperparameters == TINY
    assert {"torch", "numpy", "delaycomp"} <= set(meta.versions)


def test_checkpoint_round_trip_gives_identical_predictions(tmp_path, dataset, trained):
    weights, meta_path = save_checkpoint(tmp_path / "x_mv", trained.model, trained.meta)
    assert weights.name == "x_mv.safetensors" and meta_path.name == "x_mv.json"
    assert json.loads(meta_path.read_text())["training"]["lambda"] == 0.0
    model, meta = load_checkpoint(tmp_path / "x_mv", variable="x_mv", window=10, horizon=1)
    sha256 = hashlib.sha256(weights.read_bytes()).hexdigest()  # recorded in the JSON
    assert meta == trained.meta.model_copy(update={"weights_sha256": sha256})
    assert torch.equal(predict(model, dataset, meta), predict(trained.model, dataset, meta))


def test_the_same_weights_give_the_same_file_bytes(tmp_path, trained):
    """The header's metadata entries are written in key order (safetensors' own order changes
    from call to call), so a retrained identical network gives an identical file."""
    files = [save_checkpoint(tmp_path / f"x_mv_{i}", trained.model, trained.meta)[0].read_bytes()
             for i in range(5)]
    assert len(set(files)) == 1
    size = int.from_bytes(files[0][:8], "little")
    entries = json.loads(files[0][8:8 + size])["__metadata__"]
    assert list(entries) == sorted(HEADER_FIELDS)


@pytest.mark.parametrize(
    ("expect", "field"),
    [
        ({"horizon": 0}, "horizon"),
        ({"window": 50}, "window"),
        ({"variable": "f_ev"}, "variable"),
        ({"feature_order": ("x_p_delayed", "x_delayed", "dx_delayed", "dx_p_delayed")},
         "feature_order"),
        ({"architecture": {"cell": "gru"}}, "architecture.cell"),
        ({"architecture": {"units": 13}}, "architecture.units"),
    ],
)
def test_mismatched_checkpoint_is_refused(tmp_path, trained, expect, field):
    save_checkpoint(tmp_path / "x_mv", trained.model, trained.meta)
    with pytest.raises(CheckpointError, match=f"field '{field}'"):
        load_checkpoint(tmp_path / "x_mv", **expect)


def test_weights_that_do_not_fit_the_metadata_are_refused(tmp_path, trained):
    _, meta_path = save_checkpoint(tmp_path / "x_mv", trained.model, trained.meta)
    meta = json.loads(meta_path.read_text())
    meta["architecture"]["units"] = 20
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="architecture"):
        load_checkpoint(tmp_path / "x_mv")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "f_ev")


def test_history_written_as_csv_and_parquet(tmp_path, trained):
    csv_path, parquet_path = write_history(tmp_path / "x_mv_history", trained.history)
    with csv_path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(HISTORY_COLUMNS) and len(rows) == 40
    assert float(rows[-1]["val_loss"]) == pytest.approx(trained.history["val_loss"][-1])
    assert pq.read_table(parquet_path).column_names == list(HISTORY_COLUMNS)


def test_packaged_profiles_hold_table_1():
    paper = load_profile("paper")
    rows = {v: paper.hyperparameters(v) for v in ("x_mv", "x_mw", "f_ev", "f_ew")}
    assert [(r.learning_rate, r.dense_units, r.depth, r.units, r.clip_threshold)
            for r in rows.values()] == [(0.00230, 118, 2, 162, 0.07), (0.00016, 174, 3, 92, 1.12),
                                        (0.00095, 151, 2, 188, 0.80), (0.00076, 207, 4, 75, 0.92)]
    assert paper.window == 50
    quick = load_profile("quick")
    assert quick.hyperparameters("f_ew").units < 75
    with pytest.raises(ConfigError, match="no profile 'fast'"):
        load_profile("fast")


def test_diverging_training_is_a_clear_error(dataset):
    wild = TINY.model_copy(update={"learning_rate": 1e30, "clip_threshold": 1e30})
    with pytest.raises(ValueError, match="never finite"):
        train(dataset, "x_mv", profile(epochs=3, patience=2), hyperparameters=wild,
              progress=False)


def test_own_physics_form_round_trips_through_the_checkpoint(tmp_path, dataset):
    result = train(dataset, "x_mv", profile(epochs=2, lam=0.1, physics="own"), progress=False)
    assert result.meta.training.physics == "own"
    weights, meta_path = save_checkpoint(tmp_path / "x_mv", result.model, result.meta)
    assert json.loads(meta_path.read_text())["training"]["physics"] == "own"
    _, meta = load_checkpoint(tmp_path / "x_mv")
    sha256 = hashlib.sha256(weights.read_bytes()).hexdigest()
    assert meta == result.meta.model_copy(update={"weights_sha256": sha256})
    assert profile().physics == "conv"  # the default: the conventional predictor's x_p


def test_own_physics_term_pulls_the_own_residual_down(dataset):
    free = train(dataset, "x_mv", profile(physics="own"), progress=False)
    tied = train(dataset, "x_mv", profile(physics="own", lam=10.0), progress=False)
    assert tied.history["train_physics_mse"][-1] < 0.5 * free.history["train_physics_mse"][-1]
    # lambda 0: the own form's residual is logged, not weighted, so the network is the same
    # as the conv form's.
    conv = train(dataset, "x_mv", profile(), progress=False)
    assert free.history["train_loss"] == conv.history["train_loss"]


def test_unknown_physics_form_is_refused():
    with pytest.raises(ValueError, match="physics"):
        profile(physics="model")
