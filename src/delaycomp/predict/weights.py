"""A checkpoint's weights file (``<stem>.safetensors``): written with its SHA-256, read back
only when it is that file, belongs to its JSON, fits the architecture and holds finite values.

:func:`~delaycomp.predict.training.save_checkpoint` writes the file with :func:`write_weights`
and records the SHA-256 it returns in the checkpoint's JSON (``weights_sha256``);
:func:`~delaycomp.predict.training.load_checkpoint` reads it with :func:`read_weights`, which
refuses, in one line naming the file and the network's variable:

- a file that is not safetensors (truncated, random bytes, empty);
- a header whose copy of :data:`HEADER_FIELDS` differs from the JSON (swapped files);
- tensors whose shapes do not fit the JSON's architecture;
- a file whose SHA-256 is not the recorded one (a flipped byte, a replaced file);
- any NaN or infinite weight (a file saved from a diverged training, or a bad block).

A JSON from before the SHA-256 was recorded loads with a :class:`CheckpointWarning`: the
other checks still hold, and refusing would make every model trained before unusable until
retrained, for a check that guards against damage after writing.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load, save

from delaycomp.config import InputError
from delaycomp.files import atomic_write

__all__ = ["CheckpointError", "CheckpointWarning", "HEADER_FIELDS", "header", "write_weights",
           "read_weights"]

#: Metadata fields also written into the weights file's header, so that weights and JSON that do
#: not belong together (swapped files, an edited ``window``) are refused on loading.
HEADER_FIELDS = ("variable", "window", "horizon", "dt_s", "architecture")


class CheckpointError(InputError):
    """A checkpoint is missing, malformed, or not the model the caller expects."""


class CheckpointWarning(UserWarning):
    """A checkpoint loads but cannot be fully checked (no recorded SHA-256)."""


def header(meta: Any) -> dict[str, str]:
    """The :data:`HEADER_FIELDS` of ``meta`` (a checkpoint's metadata) as header strings."""
    values = meta.model_dump(mode="json", include=set(HEADER_FIELDS))
    return {k: json.dumps(values[k], sort_keys=True) if k != "variable" else values[k]
            for k in HEADER_FIELDS}


def write_weights(path: Path, state: Mapping[str, torch.Tensor], meta: Any) -> str:
    """Write ``state`` with ``meta``'s header to ``path`` (atomically); return the file's
    SHA-256 (hex)."""
    data = _sorted_metadata(save({k: v.detach().contiguous() for k, v in state.items()},
                                 metadata=header(meta)))
    atomic_write(path, lambda p: p.write_bytes(data))
    return hashlib.sha256(data).hexdigest()


def _sorted_metadata(data: bytes) -> bytes:
    """The safetensors file ``data`` with its header's ``__metadata__`` entries in key order.

    safetensors writes them in the order of a Rust hash map, which changes from one call to the
    next, so the same weights gave files of different bytes and SHA-256. The entries are the
    same strings in another order, so the header keeps its length and the tensors their offsets.
    """
    size = int.from_bytes(data[:8], "little")
    text = data[8:8 + size].decode("utf-8")
    entries = json.loads(text)["__metadata__"]  # in the file's order
    compact = {"separators": (",", ":"), "ensure_ascii": False}
    written = json.dumps(entries, **compact)
    if written not in text:
        raise ValueError("safetensors wrote its metadata in a form json does not reproduce")
    ordered = text.replace(written, json.dumps(dict(sorted(entries.items())), **compact), 1)
    return data[:8] + ordered.encode("utf-8") + data[8 + size:]


def read_weights(path: Path, meta_name: str, meta: Any,
                 shapes: Mapping[str, tuple[int, ...]]) -> dict[str, torch.Tensor]:
    """The tensors of the weights file ``path`` after every check of the module docstring.

    Parameters
    ----------
    path : Path
        The ``.safetensors`` file.
    meta_name : str
        Name of the JSON beside it, for messages.
    meta : CheckpointMeta
        Its metadata (header fields, variable, ``weights_sha256``).
    shapes : mapping
        Shape of every tensor the JSON's architecture needs.

    Raises
    ------
    CheckpointError
        On any failed check (one line naming ``path``).
    """
    try:
        data = path.read_bytes()
        with safe_open(str(path), "pt") as fh:
            found = fh.metadata() or {}
        state = load(data)
    except (SafetensorError, OSError) as err:
        raise CheckpointError(f"{path}: not a readable safetensors file ({err})") from None
    _check_header(path, found, meta_name, meta)
    for name in sorted(set(shapes) | set(state)):
        have = tuple(state[name].shape) if name in state else None
        if have != shapes.get(name):
            raise CheckpointError(
                f"{path}: tensor {name!r} has shape {have}, so the weights do not fit the "
                f"architecture in {meta_name} (it needs {shapes.get(name)})")
    _check_sha256(path, data, meta_name, meta)
    bad = {name: int((~torch.isfinite(t)).sum()) for name, t in state.items()}
    if any(bad.values()):
        raise CheckpointError(
            f"{path}: {sum(bad.values())} of the {sum(t.numel() for t in state.values())} "
            f"weights of the {meta.variable} network are NaN or infinite (in "
            f"{', '.join(repr(n) for n, k in sorted(bad.items()) if k)}): the file is damaged "
            "(retrain the model)")
    return state


def _check_header(path: Path, found: Mapping[str, str], meta_name: str, meta: Any) -> None:
    """The header's copy of :data:`HEADER_FIELDS` is the JSON's (a header from before the
    window, horizon, dt and architecture were recorded is checked on the variable only)."""
    if "variable" not in found:
        raise CheckpointError(f"{path}: the header names no variable (not written by "
                              "`delaycomp train`?)")
    recorded = header(meta)
    for key in HEADER_FIELDS:
        if key in found and found[key] != recorded[key]:
            raise CheckpointError(
                f"{path}: the weights were saved with {key} {found[key]}, but {meta_name} "
                f"says {recorded[key]}: the files do not belong together")


def _check_sha256(path: Path, data: bytes, meta_name: str, meta: Any) -> None:
    """The weights file is the one saved beside ``meta`` (a warning where none is recorded)."""
    if meta.weights_sha256 is None:
        warnings.warn(f"{path}: {meta_name} records no SHA-256 of the weights (saved before "
                      "it was recorded), so damage to the file can only be found by its shapes "
                      "and finite values; retrain to record it", CheckpointWarning, stacklevel=4)
        return
    actual = hashlib.sha256(data).hexdigest()
    if actual != meta.weights_sha256:
        raise CheckpointError(
            f"{path}: SHA-256 {actual[:12]}... differs from the {meta.weights_sha256[:12]}... "
            f"recorded in {meta_name}: the {meta.variable} network's weights file is damaged "
            "or was replaced")
