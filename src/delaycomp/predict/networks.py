"""Recurrent predictor networks of the PiLSTM framework (paper Fig 3, Section III-C).

``input (4 features) -> dense(m) -> activation -> k recurrent layers (l units) -> dense(1)``,
applied at every time step of a window (sequence to sequence). The output at the last step is
the prediction (eq 13); the outputs at the last two steps are consecutive predictions, whose
backward difference is the predicted derivative of the physics term (see
:mod:`delaycomp.predict.physics`).

Choices the paper leaves open:

- ``activation``: the paper's "activation layer" is unnamed. The default (``tanh``, in
  ``configs/pilstm.toml``) keeps the recurrent layers' inputs bounded like their own gates, has
  no dead units on the small data set (about 2000 windows) and gives a smooth map from inputs to
  outputs, which matters for a loss that differentiates the outputs in time. ``relu`` is
  available for comparison; on simulator data (an early simulator version, setup of
  :mod:`delaycomp.predict.training`, three seeds) it gave a mean ``Delta_n`` of 88.5 % against
  82.6 % for ``tanh``.
- ``cell="lstm_gru"`` (the paper's hybrid LSTM+GRU) alternates layer types starting with an
  LSTM: ``LSTM, GRU, LSTM, GRU, ...``; for ``depth = 2`` this is "an LSTM layer then a GRU
  layer". It needs ``depth >= 2``.
- Hidden and cell states start at zero for every window (Algorithm 1, ``h_0 = c_0 = 0``).
"""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import Field, model_validator
from torch import nn

from delaycomp.config import StrictModel

__all__ = ["Architecture", "RecurrentPredictorNet", "ACTIVATIONS", "MIN_DEPTH"]

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


#: Fewest recurrent layers of each cell type: the hybrid has an LSTM and a GRU layer.
MIN_DEPTH = {"lstm": 1, "gru": 1, "lstm_gru": 2}


class Architecture(StrictModel):
    """Sizes and layer types of a :class:`RecurrentPredictorNet` (stored in checkpoints)."""

    n_features: int = Field(4, ge=1)
    dense_units: int = Field(ge=1, description="m: units of the input dense layer")
    depth: int = Field(ge=1, description="k: number of recurrent layers")
    units: int = Field(ge=1, description="l: hidden units of each recurrent layer")
    cell: Literal["lstm", "gru", "lstm_gru"] = "lstm"
    activation: Literal["tanh", "relu"] = "tanh"

    @model_validator(mode="after")
    def _hybrid_needs_two_layers(self) -> Architecture:
        if self.depth < MIN_DEPTH[self.cell]:
            raise ValueError("cell 'lstm_gru' needs depth >= 2 (one LSTM and one GRU layer)")
        return self

    def layer_types(self) -> tuple[str, ...]:
        """Type of each recurrent layer, input side first (``"lstm"`` or ``"gru"``)."""
        if self.cell == "lstm_gru":
            return tuple("lstm" if i % 2 == 0 else "gru" for i in range(self.depth))
        return (self.cell,) * self.depth


class RecurrentPredictorNet(nn.Module):
    """Dense -> activation -> stacked LSTM/GRU -> dense(1), one output per time step.

    Parameters
    ----------
    n_features : int
        Input features per step (4: :data:`delaycomp.predict.physics.FEATURE_ORDER`).
    dense_units : int
        ``m``, units of the input dense layer.
    depth : int
        ``k``, number of recurrent layers.
    units : int
        ``l``, hidden units per recurrent layer.
    cell : {"lstm", "gru", "lstm_gru"}
        Recurrent layer type; ``"lstm_gru"`` alternates LSTM and GRU layers.
    activation : {"tanh", "relu"}
        Activation after the dense layer.

    Notes
    -----
    Input shape ``(batch, n, n_features)``, normalised features; output ``(batch, n)``,
    normalised predictions, ``output[:, j]`` depending on steps ``0..j`` only.
    """

    def __init__(
        self,
        n_features: int = 4,
        *,
        dense_units: int,
        depth: int,
        units: int,
        cell: str = "lstm",
        activation: str = "tanh",
    ) -> None:
        super().__init__()
        self.architecture = Architecture(
            n_features=n_features,
            dense_units=dense_units,
            depth=depth,
            units=units,
            cell=cell,
            activation=activation,
        )
        self.dense_in = nn.Linear(n_features, dense_units)
        self.activation = ACTIVATIONS[activation]()
        layer = {"lstm": nn.LSTM, "gru": nn.GRU}
        self.recurrent = nn.ModuleList(
            layer[kind](dense_units if i == 0 else units, units, batch_first=True)
            for i, kind in enumerate(self.architecture.layer_types())
        )
        self.dense_out = nn.Linear(units, 1)

    @classmethod
    def from_architecture(cls, arch: Architecture) -> RecurrentPredictorNet:
        """Build the network an :class:`Architecture` describes."""
        return cls(**arch.model_dump())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Predictions at every step: ``(batch, n, n_features) -> (batch, n)``."""
        h = self.activation(self.dense_in(x))
        for layer in self.recurrent:
            h, _ = layer(h)
        return self.dense_out(h).squeeze(-1)
