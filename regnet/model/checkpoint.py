"""Checkpoints that load without unpickling code.

A checkpoint is a ``torch.save`` of a dict holding only tensors and strings:
the state dict, the :class:`~regnet.model.config.ModelConfig` and the
:class:`~regnet.geometry.GripperConfig` as JSON, and optional JSON metadata.
It is read back with ``torch.load(weights_only=True)``; files are written to a
temporary name and renamed, so an interrupted save never leaves a torn file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from ..core.inputs import CheckpointError, check_checkpoint_file
from ..geometry.gripper import GripperConfig
from .config import ModelConfig
from .network import RegNet

FORMAT = "regnet-checkpoint"
VERSION = 1


def save_checkpoint(path: str | os.PathLike, model: RegNet, meta: dict[str, Any] | None = None,
                    extra_state: dict[str, Any] | None = None) -> Path:
    """Writes ``model`` (weights + configs) and JSON-serialisable ``meta`` atomically.

    ``extra_state`` may hold further tensors or nested dicts of tensors (optimizer state for resuming).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "model_config": model.config.to_json(),
        "gripper": json.dumps(model.gripper.to_dict(), sort_keys=True),
        "meta": json.dumps(meta or {}, sort_keys=True),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    if extra_state is not None:
        blob["extra_state"] = extra_state
    return save_atomic(path, blob)


def save_atomic(path: str | os.PathLike, blob: dict[str, Any]) -> Path:
    """``torch.save(blob)`` to a temporary file beside ``path``, then renamed onto it (never a torn file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(blob, tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600 files
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The raw checkpoint dict, validated; raises :class:`CheckpointError` with what is wrong."""
    check_checkpoint_file(path)
    path = Path(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure here means an unreadable file
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise CheckpointError(f"{path} is not a readable regnet checkpoint (corrupted or another format): {first}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a regnet checkpoint (no '{FORMAT}' marker)")
    if blob.get("version") != VERSION:
        raise CheckpointError(f"{path} has checkpoint version {blob.get('version')}, this regnet reads {VERSION}")
    for key in ("model_config", "gripper", "state_dict"):
        if key not in blob:
            raise CheckpointError(f"{path} lacks '{key}'")
    for key in ("model_config", "gripper", "meta"):
        if key in blob and not isinstance(blob[key], str):
            raise CheckpointError(f"{path}: '{key}' is a {type(blob[key]).__name__}, not a JSON string")
    state = blob["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise CheckpointError(f"{path}: 'state_dict' is not a mapping of names to tensors")
    for name, t in state.items():
        if (t.is_floating_point() or t.is_complex()) and not bool(torch.isfinite(t).all()):
            raise CheckpointError(f"{path}: the weights hold NaN or inf (first in '{name}'): the run that wrote "
                                  "them diverged; use an earlier checkpoint")
    return blob


def checkpoint_meta(blob: dict[str, Any], path: str | os.PathLike = "the checkpoint") -> dict[str, Any]:
    """The JSON metadata of a checkpoint dict (``{}`` when it has none)."""
    try:
        meta = json.loads(blob.get("meta", "{}"))
    except (json.JSONDecodeError, RecursionError) as e:  # a 'meta' nested thousands deep: no traceback
        raise CheckpointError(f"{path}: its 'meta' is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: its 'meta' is a {type(meta).__name__}, not a JSON object")
    return meta


def load_checkpoint(path: str | os.PathLike, expect_config: ModelConfig | None = None) -> tuple[RegNet, dict[str, Any]]:
    """Rebuilds the model stored at ``path``; returns ``(model in eval mode, meta)``.

    Args:
        expect_config: when given, the stored ModelConfig must equal it.
    """
    blob = read_checkpoint(path)
    meta = checkpoint_meta(blob, path)
    try:
        cfg = ModelConfig.from_json(blob["model_config"])
        gripper = GripperConfig.from_dict(json.loads(blob["gripper"]))
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as e:  # JSONDecodeError: a ValueError
        raise CheckpointError(f"{path} holds an invalid configuration: {e}") from None
    if expect_config is not None and cfg != expect_config:
        raise CheckpointError(f"{path} was trained with a different ModelConfig (variant {cfg.variant}, "
                              f"{cfg.num_points} points) than the one requested")
    try:
        model = RegNet(cfg, gripper)
        model.load_state_dict(blob["state_dict"], strict=True)
    except (RuntimeError, ValueError, TypeError) as e:
        what = " ".join(str(e).split())[:300]
        raise CheckpointError(f"{path}: weights do not match the stored ModelConfig: {what}") from None
    model.eval()
    return model, meta
