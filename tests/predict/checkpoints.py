"""Untrained checkpoints for tests of loading (no training: random weights, plain metadata)."""

from pathlib import Path

import torch

from delaycomp.data.datasets import DT_S, Normalisation
from delaycomp.predict.conventional import FEATURE_NAMES
from delaycomp.predict.networks import Architecture, RecurrentPredictorNet
from delaycomp.predict.training import (
    CheckpointMeta,
    TrainingSettings,
    VariableHyperparameters,
    save_checkpoint,
)
from delaycomp.signals import COUPLING_VARIABLES

ARCH = Architecture(dense_units=6, depth=1, units=5, cell="lstm")


def meta_for(variable: str, **changes) -> CheckpointMeta:
    """Metadata of a small LSTM checkpoint of ``variable`` (window 10, horizon 0)."""
    base = dict(
        variable=variable, architecture=ARCH,
        hyperparameters=VariableHyperparameters(learning_rate=0.01, dense_units=6, depth=1,
                                                units=5, clip_threshold=1.0),
        training=TrainingSettings(epochs=1, batch_size=8, patience=1, lam=0.0, threads=1),
        feature_order=FEATURE_NAMES,
        normalisation=Normalisation(feature_mean=(0.0,) * 4, feature_std=(1.0,) * 4,
                                    target_mean=0.0, target_std=1.0),
        window=10, horizon=0, dt_s=DT_S, alpha=0.57, beta=1.12, data_sha256="0" * 64,
        best_epoch=1, epochs_run=1, best_val_loss=1.0, versions={},
    )
    return CheckpointMeta(**(base | changes))


def write_models(folder: Path, variables=COUPLING_VARIABLES, seed: int = 0) -> Path:
    """A models folder (as ``delaycomp train-all`` writes) with random-weight LSTMs drawn
    from ``seed`` (two seeds: two "training seeds" of one predictor)."""
    torch.manual_seed(seed)
    for variable in variables:
        save_checkpoint(folder / variable, RecurrentPredictorNet.from_architecture(ARCH),
                        meta_for(variable))
    return folder
