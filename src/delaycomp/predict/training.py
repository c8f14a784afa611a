"""Training of the learned predictors (paper Section III-C, Algorithm 1) and their checkpoints.

One network per coupling variable, trained on the windows of a
:class:`~delaycomp.data.datasets.CouplingDataset`:

- Loss (eq 17): ``MAE + lambda * mean(r^2)`` on the last step of each window. The data term is
  in units of the target's training std; the DDE residual ``r``
  (:func:`~delaycomp.predict.physics.physics_residual`, computed in physical units) is divided
  by the training std of ``dx/dt(t-T)``, the natural scale of a rate of change of the variable.
  So ``lambda`` weighs "one typical derivative of error in the predicted rate" against "one
  target std of error in the value", the same for all four variables.
- Target alignment (``horizon``, default 0). The conventional predictor's features at tick
  ``t_k`` include the sample that arrived at ``t_k``, and it returns ``x_p(t_k)`` built from
  them (:mod:`delaycomp.predict.conventional`). With ``horizon = 0`` the network does the same:
  the window ends with the features of tick ``k``, the target is ``x(t_k)``, and the physics
  residual at the last step uses ``F`` of those features, a known function of the input.
  ``horizon = 1`` takes eq 13 literally (target one tick after the last input row): the
  run-time predictor must then return the previous tick's prediction and ignore the newest
  arrival, and ``F`` at the target's tick depends on a sample the network has not seen, so the
  physics term cannot be satisfied from the inputs.
- ``physics`` (default ``"conv"``): which ``x_p(t-T)``, ``dx_p/dt(t-T)`` enter ``F``: the
  conventional predictor's (input features) or, ``"own"``, the network's own prediction for
  the delayed instant, from a second pass on the window ending at ``t - T`` (the data set's
  send times; :mod:`delaycomp.predict.physics`). Recorded in the checkpoint's ``training``.
- ``lambda`` default 0.01. The physics term pulls the predicted rate towards eq 11's rate, the
  thing the network should improve on, so it is a regulariser, not a target.
- Both measured on simulator data (default :class:`~delaycomp.data.datasets.DatasetSpec`,
  constant 1.25 s, networks m = 32, k = 1, l = 32, up to 60 epochs; mean ``Delta_n`` over the
  four variables and the three test sets' windows, two seeds; conventional predictor 99.9 %):
  ``horizon`` 0 / 1 at ``lambda = 0.01``: 63.9 / 72.1 %. For ``lambda`` this is superseded
  by ``delaycomp evaluate lambda-sweep`` (:mod:`delaycomp.evaluate.lambda_sweep`; open-loop
  Table III protocol, quick profile, training seeds 0-3, mean +- 95 % t interval):
  ``lambda`` 0 / 0.01 / 0.1: 61.7 +- 1.5 / 63.0 +- 2.3 / 71.8 +- 3.8 % with the ``"conv"``
  form, 61.7 +- 0.9 (0.01) and 65.8 +- 2.0 % (0.1) with ``"own"``; paired by seed against
  ``lambda = 0``, +1.3 +- 1.7 points at 0.01 (conv; own 0.0 +- 0.6). So ``lambda = 0.01``
  (kept as the paper's PiLSTM) no longer helps on this simulator, and from 0.1 on the network
  inherits eq 11's ringing (conv form: +10.0 +- 4.3 points, own +4.1 +- 2.1). An earlier
  simulator version (conventional 152 %, three seeds) had ``lambda`` 0 / 0.01 / 0.03 / 0.1 /
  0.3 / 1: 91.2 / 82.6 / 88.3 / 116.5 / 129.2 / 135.3 %. Revisit when the simulator changes.
- Adam with the Table I initial learning rate (constant), gradient-norm clipping at the Table I
  threshold, full backpropagation through time over each 50-step window, mini-batches of
  windows in a seeded random order. Batch 64 (31 steps per epoch on the protocol's 1950
  training windows), at most 150 epochs, patience 15 (the paper gives none of them): at Table I
  sizes on simulator data the best validation epoch came at 4-12 and training stopped after
  19-27 epochs, so 150 is a cap, not a budget.
- Validation loss (Algorithm 1): ``||y_hat - y||_2 / sqrt(N)`` over the validation windows
  (RMSE in target-std units). Early stopping after ``patience`` epochs without improvement; the
  best epoch's weights are restored.
- Deterministic on CPU: seeded initialisation and batch order, deterministic algorithms, a fixed
  thread count (``threads``, 2 on the reference machine), all restored after training.

Checkpoints: ``<stem>.safetensors`` (weights, no pickle) and ``<stem>.json``
(:class:`CheckpointMeta`: architecture, hyperparameters, feature order, normalisation, window,
horizon, variable, eq 11 gains of the physics term, training-data SHA-256, versions).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import pyarrow as pa
import pyarrow.parquet as pq
import torch
from pydantic import ConfigDict, Field, model_validator
from tqdm.auto import tqdm

from delaycomp.config import ConfigError, StrictModel, load_toml, packaged_config
from delaycomp.data.datasets import DT_S, CouplingDataset, Normalisation, fit_normalisation
from delaycomp.files import FolderLock, atomic_write, write_text
from delaycomp.predict.conventional import FEATURE_NAMES
from delaycomp.predict.networks import Architecture, RecurrentPredictorNet
from delaycomp.predict.physics import physics_residual, pilstm_loss
from delaycomp.predict.weights import (
    CheckpointError,
    CheckpointWarning,
    read_weights,
    write_weights,
)
from delaycomp.provenance import versions
from delaycomp.signals import COUPLING_VARIABLES

__all__ = [
    "VariableHyperparameters",
    "TrainingSettings",
    "TrainingProfile",
    "TuningSpace",
    "PilstmConfig",
    "load_pilstm_config",
    "dump_pilstm_config",
    "load_profile",
    "CheckpointMeta",
    "CheckpointError",
    "CheckpointWarning",
    "TrainResult",
    "train",
    "train_models",
    "torch_state",
    "save_checkpoint",
    "load_checkpoint",
    "write_history",
    "HISTORY_COLUMNS",
]

HISTORY_COLUMNS = (
    "epoch", "train_loss", "train_data_mae", "train_physics_mse", "val_loss", "val_physics_mse",
    "wall_s",
)
"""Per-epoch log: eq 17, eq 15 and eq 16 on the training windows (means over batches), the
validation RMSE (early-stopping criterion) and physics term, all normalised, and the epoch's
wall time in s."""

_FORMAT = 1
_RATE = FEATURE_NAMES.index("dx_delayed")  # its std scales the DDE residual


class VariableHyperparameters(StrictModel):
    """Table I row: optimiser and network sizes of one coupling variable's model."""

    learning_rate: float = Field(gt=0.0, le=1.0)
    dense_units: int = Field(ge=1)
    depth: int = Field(ge=1)
    units: int = Field(ge=1)
    clip_threshold: float = Field(gt=0.0, le=1e6)


class TrainingSettings(StrictModel):
    """Optimisation settings shared by the variables of a profile (``configs/pilstm.toml``)."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    epochs: int = Field(ge=1)
    batch_size: int = Field(ge=1)
    patience: int = Field(ge=1)
    lam: float = Field(alias="lambda", ge=0.0, le=1e6)
    physics: Literal["conv", "own"] = "conv"
    threads: int = Field(ge=1)
    seed: int = 0


class TrainingProfile(TrainingSettings):
    """A named profile of ``configs/pilstm.toml``: settings, input shape and Table I rows."""

    activation: Literal["tanh", "relu"] = "tanh"
    window: int = Field(ge=2)
    horizon: int = Field(ge=0)
    variables: dict[str, VariableHyperparameters]

    @model_validator(mode="after")
    def _known_variables(self) -> TrainingProfile:
        unknown = sorted(set(self.variables) - set(COUPLING_VARIABLES))
        if unknown:
            raise ValueError(f"unknown coupling variables {unknown}; expected {COUPLING_VARIABLES}")
        return self

    @property
    def settings(self) -> TrainingSettings:
        """The optimisation settings alone (what a checkpoint records besides the sizes)."""
        return TrainingSettings(**self.model_dump(include=set(TrainingSettings.model_fields)))

    def hyperparameters(self, variable: str) -> VariableHyperparameters:
        """Table I row of ``variable``; ``ConfigError`` if the profile has none."""
        try:
            return self.variables[variable]
        except KeyError:
            raise ConfigError(
                f"profile has no [variables.{variable}] table (it has "
                f"{', '.join(self.variables) or 'none'})"
            ) from None


class TuningSpace(StrictModel):
    """Search ranges ``[low, high]`` of the Bayesian optimisation (``[tuning]`` table)."""

    learning_rate: tuple[float, float]
    dense_units: tuple[int, int]
    depth: tuple[int, int]
    units: tuple[int, int]
    clip_threshold: tuple[float, float]

    @model_validator(mode="after")
    def _ordered(self) -> TuningSpace:
        for name in type(self).model_fields:
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"{name}: need 0 < low <= high, got [{low}, {high}]")
        return self


class PilstmConfig(StrictModel):
    """Content of ``configs/pilstm.toml`` (or a file in the same format)."""

    profiles: dict[str, TrainingProfile]
    tuning: TuningSpace | None = None


def load_pilstm_config(path: str | Path | None = None) -> PilstmConfig:
    """Read a profiles file (default: the packaged ``configs/pilstm.toml``)."""
    return load_toml(path if path is not None else packaged_config("pilstm.toml"), PilstmConfig)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    return "[" + ", ".join(_toml_value(v) for v in value) + "]"


def _toml_table(name: str, values: Mapping[str, Any]) -> list[str]:
    return [f"[{name}]", *(f"{key} = {_toml_value(v)}" for key, v in values.items()), ""]


def dump_pilstm_config(config: PilstmConfig) -> str:
    """TOML text of a profiles file, in the format of ``configs/pilstm.toml``.

    ``load_pilstm_config`` of the written text gives ``config`` back.
    """
    lines = ["# Training profiles of the learned predictors (format: configs/pilstm.toml).", ""]
    for name, profile in config.profiles.items():
        lines += _toml_table(f"profiles.{name}",
                             profile.model_dump(by_alias=True, exclude={"variables"}))
        for variable, hyper in profile.variables.items():
            lines += _toml_table(f"profiles.{name}.variables.{variable}", hyper.model_dump())
    if config.tuning is not None:
        lines += _toml_table("tuning", config.tuning.model_dump())
    return "\n".join(lines)


def load_profile(name: str = "paper", path: str | Path | None = None) -> TrainingProfile:
    """The profile ``name`` of a profiles file (default file: the packaged one)."""
    config = load_pilstm_config(path)
    try:
        return config.profiles[name]
    except KeyError:
        raise ConfigError(
            f"{path or packaged_config('pilstm.toml')}: no profile {name!r} (profiles: "
            f"{', '.join(config.profiles)})"
        ) from None


class CheckpointMeta(StrictModel):
    """JSON metadata stored beside a network's weights.

    Attributes
    ----------
    variable : str
        Coupling variable the model predicts.
    architecture : Architecture
        Layer sizes and types (rebuilds the network).
    hyperparameters : VariableHyperparameters
        Table I row used.
    training : TrainingSettings
        Epochs, batch size, patience, lambda, threads, seed.
    feature_order : tuple of str
        Input features along the last axis (:data:`FEATURE_NAMES`).
    normalisation : Normalisation
        z-score statistics of features and target (training split).
    window : int
        Input steps ``n``.
    horizon : int
        Ticks from the last input row to the target.
    dt_s : float
        Tick period, s.
    alpha, beta : float
        eq 11 gains of the conventional predictor that made the ``x_p`` feature (and of ``F``).
    warm_up : {"conv", "rest"}
        What the run-time predictor returns before its first full window: ``"conv"``, the
        conventional prediction (the training data had no run from its start); ``"rest"``, the
        network's output over a window whose rows before the first sample held (one of the link's
        first packets) are the system at rest (zero features), as the training data's runs from rest
        are laid out (:meth:`~delaycomp.data.datasets.CouplingDataset.windows`).
    data_sha256 : str
        Content hash of the training data table.
    best_epoch, epochs_run : int
        Epoch of the kept weights (1-based) and epochs trained.
    best_val_loss : float
        Validation RMSE of the kept weights (target-std units).
    versions : dict
        Package versions that trained the model.
    weights_sha256 : str or None
        SHA-256 (hex) of the ``.safetensors`` file, recorded by :func:`save_checkpoint` and
        checked by :func:`load_checkpoint`; None in checkpoints saved before it was recorded
        (loaded with a :class:`CheckpointWarning`).
    """

    format: int = _FORMAT
    variable: str
    architecture: Architecture
    hyperparameters: VariableHyperparameters
    training: TrainingSettings
    feature_order: tuple[str, ...]
    normalisation: Normalisation
    window: int = Field(ge=1)
    horizon: int = Field(ge=0)
    dt_s: float = Field(gt=0.0)
    alpha: float
    beta: float
    warm_up: Literal["conv", "rest"] = "conv"
    data_sha256: str
    best_epoch: int
    epochs_run: int
    best_val_loss: float
    versions: dict[str, str]
    weights_sha256: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")


@dataclass
class TrainResult:
    """A trained network, its metadata and per-epoch log (:data:`HISTORY_COLUMNS`)."""

    model: RecurrentPredictorNet
    meta: CheckpointMeta
    history: dict[str, list[float]]


@contextlib.contextmanager
def torch_state(threads: int) -> Iterator[None]:
    """Fixed thread count and deterministic algorithms, restored on exit.

    Switching deterministic algorithms on and off costs about 0.4 s each way; a caller that
    trains many networks holds this once around them all (the inner ones then change
    nothing).

    Deterministic mode by default also fills every tensor torch allocates uninitialised with
    NaN (``torch.utils.deterministic.fill_uninitialized_memory``), a guard against kernels that
    read memory before writing it. The kernels training uses write every element before reading
    it (the trained weights are the same bits with and without the fill:
    ``tests/predict/test_training.py``), so the fill only costs time: 10 % of an LSTM's training
    (the oneDNN LSTM's workspaces); it is off inside this context and restored on exit.
    """
    previous_threads = torch.get_num_threads()
    previous_det = torch.are_deterministic_algorithms_enabled()
    previous_fill = torch.utils.deterministic.fill_uninitialized_memory
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    torch.utils.deterministic.fill_uninitialized_memory = False
    try:
        yield
    finally:
        torch.set_num_threads(previous_threads)
        torch.use_deterministic_algorithms(previous_det)
        torch.utils.deterministic.fill_uninitialized_memory = previous_fill


@dataclass(frozen=True)
class _Batch:
    """Normalised windows ``x``, targets ``y``, physical target-tick features ``f``; for the
    ``"own"`` form also the normalised delayed windows ``x_delayed``, their interval in ticks
    and the mask of windows whose delayed window exists (else all three are None)."""

    x: torch.Tensor
    y: torch.Tensor
    f: torch.Tensor
    x_delayed: torch.Tensor | None = None
    interval_ticks: torch.Tensor | None = None
    valid: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.y)

    def __getitem__(self, idx: torch.Tensor) -> _Batch:
        return _Batch(*(None if v is None else v[idx] for v in vars(self).values()))


def _tensors(dataset: CouplingDataset, variable: str, segment: str, profile: TrainingProfile,
             norm: Normalisation) -> _Batch:
    """All windows of one segment as a :class:`_Batch`."""
    w = dataset.windows(variable, segment, profile.window, profile.horizon)
    if len(w) == 0:
        raise ConfigError(f"{variable}: segment {segment!r} has no windows of {profile.window} "
                          f"steps with horizon {profile.horizon}")
    own = {}
    if profile.physics == "own":
        d = dataset.delayed_windows(variable, segment, profile.window, profile.horizon)
        own = {"x_delayed": torch.from_numpy(norm.features(d.features)).float(),
               "interval_ticks": torch.from_numpy(d.interval_ticks), "valid":
               torch.from_numpy(d.valid)}
    return _Batch(torch.from_numpy(norm.features(w.features)).float(),
                  torch.from_numpy(norm.target(w.target)).float(),
                  torch.from_numpy(w.target_features).float(), **own)


def _warm_up(dataset: CouplingDataset, variable: str, profile: TrainingProfile) -> str:
    """``"rest"`` if training windows begin before their run (runs from rest), else ``"conv"``."""
    w = dataset.windows(variable, "train", profile.window, profile.horizon)
    return "rest" if w.from_rest.any() else "conv"


def _losses(model: RecurrentPredictorNet, batch: _Batch, loss: _Loss
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(total, data_mae, physics_mse, prediction)`` of a batch (normalised units)."""
    norm = loss.norm
    out = model(batch.x)
    now, prev = out[:, -1], out[:, -2]
    own = {}
    if batch.x_delayed is not None:  # "own" form: the network's prediction at t - T
        out_delayed = norm.target_inverse(model(batch.x_delayed))
        last = out_delayed.shape[1] - 1
        before = out_delayed.gather(1, (last - batch.interval_ticks)[:, None])[:, 0]
        own = {"xp_delayed": out_delayed[:, -1],
               "dxp_delayed": (out_delayed[:, -1] - before) / (batch.interval_ticks * DT_S)}
    residual = physics_residual(norm.target_inverse(now), norm.target_inverse(prev), DT_S,
                                batch.f, loss.alpha, loss.beta, **own) / norm.feature_std[_RATE]
    if batch.valid is not None:
        residual = residual[batch.valid] if bool(batch.valid.any()) else residual[:1] * 0.0
    total, data, phys = pilstm_loss(now, batch.y, residual, loss.lam)
    return total, data, phys, now


def train(
    dataset: CouplingDataset,
    variable: str,
    profile: TrainingProfile,
    *,
    cell: Literal["lstm", "gru", "lstm_gru"] = "lstm",
    hyperparameters: VariableHyperparameters | None = None,
    progress: bool = True,
    on_epoch: Callable[[int, float], None] | None = None,
) -> TrainResult:
    """Train one network on ``dataset``'s ``train`` windows, stopping on the ``val`` windows.

    Parameters
    ----------
    dataset : CouplingDataset
        Data with ``train`` and ``val`` segments for ``variable``.
    variable : str
        Coupling variable.
    profile : TrainingProfile
        Settings, window, horizon (e.g. :func:`load_profile`).
    cell : {"lstm", "gru", "lstm_gru"}
        Recurrent layer type (``lstm`` with ``lambda > 0`` is the PiLSTM).
    hyperparameters : VariableHyperparameters, optional
        Overrides the profile's row for ``variable`` (tuning trials).
    progress : bool
        Show a tqdm bar with the loss terms.
    on_epoch : callable, optional
        ``on_epoch(epoch, val_loss)`` after each validation (a tuning trial's pruner; what it
        raises ends training and propagates).

    Returns
    -------
    TrainResult
        The best-validation network (eval mode), its metadata and the per-epoch log.
    """
    hyper = hyperparameters or profile.hyperparameters(variable)
    norm = fit_normalisation(dataset, variable)
    gains = dataset.manifest["predictor"]["gains"][variable]
    alpha, beta = float(gains["alpha"]), float(gains["beta"])
    train_set, val_set = (_tensors(dataset, variable, segment, profile, norm)
                          for segment in ("train", "val"))
    arch = Architecture(dense_units=hyper.dense_units, depth=hyper.depth, units=hyper.units,
                        cell=cell, activation=profile.activation)
    with torch_state(profile.threads):
        torch.manual_seed(profile.seed)
        model = RecurrentPredictorNet.from_architecture(arch)
        fit = _fit(model, train_set, val_set, _Loss(norm, alpha, beta, profile.lam), profile,
                   hyper, f"{variable} {cell}", progress, on_epoch)
        model.load_state_dict(fit.best_state)
        model.eval()
    meta = CheckpointMeta(
        variable=variable, architecture=arch, hyperparameters=hyper, training=profile.settings,
        feature_order=FEATURE_NAMES, normalisation=norm, window=profile.window,
        horizon=profile.horizon, dt_s=DT_S, alpha=alpha, beta=beta,
        warm_up=_warm_up(dataset, variable, profile),
        data_sha256=dataset.manifest["sha256"][variable], best_epoch=fit.best_epoch,
        epochs_run=len(fit.history["epoch"]), best_val_loss=fit.best_val, versions=versions(),
    )
    return TrainResult(model, meta, fit.history)


def train_models(dataset: CouplingDataset, profile: TrainingProfile, out: str | Path, *,
                 cell: Literal["lstm", "gru", "lstm_gru"] = "lstm",
                 variables: tuple[str, ...] = COUPLING_VARIABLES, progress: bool = True,
                 report: Callable[[str], None] | None = print) -> dict[str, CheckpointMeta]:
    """Train and save one network per variable (``delaycomp train`` / ``train-all``).

    Writes ``out/<variable>.safetensors|.json`` (:func:`save_checkpoint`) and the per-epoch log
    ``out/<variable>_history.csv|.parquet``; ``report`` gets one line per variable. ``out`` is
    locked meanwhile (:class:`~delaycomp.files.FolderLock`: a second training there is refused).

    Returns
    -------
    dict
        The metadata of each saved checkpoint, by variable.
    """
    out, metas = Path(out), {}
    with FolderLock(out, "models folder"):
        for variable in variables:
            result = train(dataset, variable, profile, cell=cell, progress=progress)
            save_checkpoint(out / variable, result.model, result.meta)
            write_history(out / f"{variable}_history", result.history)
            meta = metas[variable] = result.meta
            if report is not None:
                start = ("the network from the first sample (trained on runs from rest)"
                         if meta.warm_up == "rest" else "conv until the first window is full")
                report(f"{variable}: best validation RMSE {meta.best_val_loss:.4f} (target "
                       f"stds) at epoch {meta.best_epoch}/{meta.epochs_run}; start-up: {start}; "
                       f"wrote {out / variable}.safetensors")
    return metas


@dataclass(frozen=True)
class _Loss:
    """What the loss of a batch needs besides the network and the batch."""

    norm: Normalisation
    alpha: float
    beta: float
    lam: float


@dataclass
class _Fit:
    best_val: float
    best_epoch: int
    best_state: dict | None
    history: dict[str, list[float]]


def _fit(model: RecurrentPredictorNet, train_set: _Batch, val_set: _Batch, loss: _Loss,
         profile: TrainingProfile, hyper: VariableHyperparameters, desc: str, progress: bool,
         on_epoch: Callable[[int, float], None] | None) -> _Fit:
    """Adam epochs with early stopping on the validation RMSE; keeps the best state (refuses a
    training whose validation loss was never finite)."""
    # foreach: one call per step for all parameters, the same arithmetic in the same order as
    # the per-parameter loop (the same bits; docs/startup.md, "Training's cost")
    optimiser = torch.optim.Adam(model.parameters(), lr=hyper.learning_rate, foreach=True)
    order = torch.Generator().manual_seed(profile.seed)
    fit = _Fit(math.inf, 0, None, {name: [] for name in HISTORY_COLUMNS})
    bar = tqdm(range(1, profile.epochs + 1), desc=desc, unit="epoch", disable=not progress,
               leave=False)
    for epoch in bar:
        start = time.perf_counter()
        means = _train_epoch(model, optimiser, train_set, order, loss, profile.batch_size,
                             hyper.clip_threshold)
        val_rmse, val_phys = _validate(model, val_set, loss)
        row = [epoch, *means, val_rmse, val_phys, time.perf_counter() - start]
        for name, value in zip(HISTORY_COLUMNS, row, strict=True):
            fit.history[name].append(float(value))
        if val_rmse < fit.best_val:
            fit.best_val, fit.best_epoch = val_rmse, epoch
            fit.best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        bar.set_postfix(data=f"{means[1]:.4f}", phys=f"{means[2]:.4f}", val=f"{val_rmse:.4f}",
                        best=fit.best_epoch)
        if on_epoch is not None:
            on_epoch(epoch, val_rmse)
        if epoch - fit.best_epoch >= profile.patience:
            break
    bar.close()
    if fit.best_state is None:
        raise ConfigError(f"{desc}: the validation loss was never finite (training diverged); "
                          f"try a lower learning rate than {hyper.learning_rate}")
    return fit


def _train_epoch(model: RecurrentPredictorNet, optimiser: torch.optim.Optimizer,
                 data: _Batch, order: torch.Generator, loss: _Loss, batch_size: int,
                 clip_threshold: float) -> list[float]:
    """One pass over shuffled batches; the mean total, data and physics losses."""
    model.train()
    sums = torch.zeros(3)
    batches = torch.randperm(len(data), generator=order).split(batch_size)
    for idx in batches:
        total, part_data, phys, _ = _losses(model, data[idx], loss)
        optimiser.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip_threshold)
        optimiser.step()
        sums += torch.stack([total.detach(), part_data.detach(), phys.detach()])
    return (sums / len(batches)).tolist()


def _validate(model: RecurrentPredictorNet, data: _Batch, loss: _Loss) -> tuple[float, float]:
    """Validation RMSE and physics MSE (normalised units) over all windows (no autograd
    bookkeeping: inference mode)."""
    model.eval()
    sq_err, sq_res = 0.0, 0.0
    with torch.inference_mode():
        for idx in torch.arange(len(data)).split(1024):
            _, _, phys, pred = _losses(model, data[idx], loss)
            sq_err += float(((pred - data.y[idx]) ** 2).sum())
            sq_res += float(phys) * len(idx)
    return math.sqrt(sq_err / len(data)), sq_res / len(data)


def _paths(stem: str | Path) -> tuple[Path, Path]:
    stem = Path(stem)
    if stem.suffix in (".safetensors", ".json"):
        stem = stem.with_suffix("")
    return stem.with_name(stem.name + ".safetensors"), stem.with_name(stem.name + ".json")


def save_checkpoint(stem: str | Path, model: RecurrentPredictorNet,
                    meta: CheckpointMeta) -> tuple[Path, Path]:
    """Write ``<stem>.safetensors`` (weights, with
    :data:`~delaycomp.predict.weights.HEADER_FIELDS` of the metadata in the header) and
    ``<stem>.json`` (metadata, with the weights file's SHA-256), each atomically.

    Returns
    -------
    weights_path, meta_path : pathlib.Path
    """
    if model.architecture != meta.architecture:
        raise CheckpointError("the model's architecture differs from the metadata's")
    weights, meta_path = _paths(stem)
    sha256 = write_weights(weights, model.state_dict(), meta)
    meta = meta.model_copy(update={"weights_sha256": sha256})
    write_text(meta_path, json.dumps(meta.model_dump(mode="json", by_alias=True), indent=2)
               + "\n")
    return weights, meta_path


def load_checkpoint(
    stem: str | Path,
    *,
    variable: str | None = None,
    feature_order: tuple[str, ...] | None = FEATURE_NAMES,
    window: int | None = None,
    horizon: int | None = None,
    architecture: Architecture | Mapping[str, Any] | None = None,
) -> tuple[RecurrentPredictorNet, CheckpointMeta]:
    """Load a checkpoint, checking it is the model the caller expects.

    Besides the expectations below, the weights must belong to the JSON and be intact
    (:func:`~delaycomp.predict.weights.read_weights`: header, shapes, the recorded SHA-256,
    finite values), and ``dt_s`` must be the 10 Hz tick :data:`~delaycomp.data.datasets.DT_S`
    the simulator and data sets use.

    Parameters
    ----------
    stem : str or Path
        ``DIR/name`` (with or without ``.safetensors`` / ``.json``).
    variable, feature_order, window, horizon, architecture : optional
        Expected values; ``None`` accepts any. ``architecture`` may list only some fields
        (e.g. ``{"cell": "gru"}``). By default the feature order must be :data:`FEATURE_NAMES`.

    Returns
    -------
    model, meta
        The network in eval mode and its metadata.

    Raises
    ------
    CheckpointError
        If a file is missing or malformed, or a field differs from the expectation (the message,
        one line, names the file and the field).
    """
    weights, meta_path = _paths(stem)
    for path in (weights, meta_path):
        if not path.is_file():
            raise CheckpointError(f"{path}: checkpoint file not found")
    meta = _read_meta(meta_path)
    expected: dict[str, Any] = {"variable": variable, "feature_order": feature_order,
                                "window": window, "horizon": horizon}
    if isinstance(architecture, Architecture):
        architecture = architecture.model_dump()
    for key, value in (architecture or {}).items():
        expected[f"architecture.{key}"] = value
    _check_expected(meta, meta_path, expected)
    model = RecurrentPredictorNet.from_architecture(meta.architecture)
    shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    model.load_state_dict(read_weights(weights, meta_path.name, meta, shapes))
    model.eval()
    return model, meta


def _check_expected(meta: CheckpointMeta, meta_path: Path, expected: dict[str, Any]) -> None:
    """Each ``field`` (dotted) of ``meta`` equals its expected value (``None``: any)."""
    for field, want in expected.items():
        if want is None:
            continue
        have: Any = meta
        for part in field.split("."):
            have = getattr(have, part)
        if (tuple(have) if isinstance(have, tuple | list) else have) != (
            tuple(want) if isinstance(want, tuple | list) else want
        ):
            raise CheckpointError(f"{meta_path}: field {field!r} is {have!r}, expected {want!r}")


def _read_meta(meta_path: Path) -> CheckpointMeta:
    try:
        meta = CheckpointMeta.model_validate_json(meta_path.read_text(encoding="utf-8"))
    except (ValueError, OSError) as err:  # pydantic's ValidationError is a ValueError
        first = str(err).splitlines()
        raise CheckpointError(f"{meta_path}: not a valid checkpoint metadata file "
                              f"({'; '.join(line.strip() for line in first[:3])})") from None
    if not math.isclose(meta.dt_s, DT_S, rel_tol=1e-9):
        raise CheckpointError(f"{meta_path}: dt_s is {meta.dt_s!r} s, but the simulator and the "
                              f"data sets tick every {DT_S} s")
    return meta


def write_history(stem: str | Path, history: Mapping[str, list[float]]) -> tuple[Path, Path]:
    """Write the per-epoch log as ``<stem>.csv`` and ``<stem>.parquet``."""
    stem = Path(stem)
    csv_path, parquet_path = stem.with_suffix(".csv"), stem.with_suffix(".parquet")
    columns = list(history)
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(columns)
    writer.writerows(zip(*(history[c] for c in columns), strict=True))
    atomic_write(csv_path, lambda p: p.write_bytes(text.getvalue().encode("utf-8")))
    table = pa.table({c: history[c] for c in columns})
    atomic_write(parquet_path, lambda p: pq.write_table(table, p))
    return csv_path, parquet_path
