"""Offline one-step prediction error of trained networks on a data set (paper Table II).

:func:`one_step_rmse` scores one checkpoint; :func:`one_step_table` the checkpoints of several
model folders (one per training seed), per variable and segment the mean RMSE over the folders
with its Student t interval (``delaycomp evaluate one-step``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from delaycomp.data.datasets import DT_S, CouplingDataset
from delaycomp.evaluate.intervals import t_interval
from delaycomp.signals import COUPLING_VARIABLES

__all__ = ["SEGMENTS", "one_step_rmse", "one_step_table"]

#: The data set's segments in Table II's order: the training split and the three tests.
SEGMENTS = ("train", "test1", "test2", "test3")


def one_step_rmse(checkpoint: str | Path, dataset: CouplingDataset, variable: str,
                  segments: Sequence[str] = SEGMENTS) -> dict[str, float]:
    """RMSE (variable's unit) of a checkpoint's one-step predictions on each segment.

    The network sees each segment's windows (normalised with the checkpoint's statistics) and
    its last-step output, denormalised, is compared with the undelayed target (paper eq 18).
    """
    import torch

    from delaycomp.predict.training import CheckpointError, load_checkpoint

    model, meta = load_checkpoint(checkpoint, variable=variable)
    data_dt_s = dataset.manifest.get("dt_s", DT_S)
    if not math.isclose(meta.dt_s, data_dt_s, rel_tol=1e-9):
        raise CheckpointError(f"{checkpoint}: trained at dt_s {meta.dt_s} s, but the data set "
                              f"ticks every {data_dt_s} s")
    norm = meta.normalisation
    out = {}
    with torch.inference_mode():
        for segment in segments:
            w = dataset.windows(variable, segment, meta.window, meta.horizon)
            x = torch.from_numpy(norm.features(w.features)).float()
            pred = np.concatenate([model(b)[:, -1].numpy() for b in x.split(1024)])
            err = norm.target_inverse(pred) - w.target
            out[segment] = float(np.sqrt(np.mean(err ** 2)))
    return out


def one_step_table(folders: Sequence[str | Path], dataset: CouplingDataset,
                   confidence: float = 0.95) -> list[dict]:
    """Per coupling variable: ``replicas`` (the folders), and per segment the mean over the
    folders of :func:`one_step_rmse` and the t-interval half-width (``<segment>_ci``; NaN for
    one folder)."""
    rows = []
    for variable in COUPLING_VARIABLES:
        scores = [one_step_rmse(Path(f) / variable, dataset, variable) for f in folders]
        row: dict = {"variable": variable, "replicas": len(scores)}
        for segment in SEGMENTS:
            row[segment], row[f"{segment}_ci"] = t_interval([s[segment] for s in scores],
                                                            confidence)
        rows.append(row)
    return rows
