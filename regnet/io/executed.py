"""The saved views of executed candidates (``python -m benchmarks.hold_study --save-views``): per attempt of a
clutter round, what HoldNet (:mod:`regnet.model.holdnet`) is given at inference and what the simulation made
of each candidate. Written by the study, read for training (``python -m regnet.train_hold --executed``) and
for scoring HoldNet files (``python -m benchmarks.hold_study --analyse DIR --hold-net FILE``).

A run folder holds ``rounds.jsonl`` (one line per finished round, with its ``index``) and
``views/r<round>_a<attempt>.npz`` with

- ``points (N, 3)`` float32: the capture's points (``Detections.capture.points``), world frame (z up, the
  support plane at z = 0), metres;
- ``poses (K, 4, 4)`` float32: ``T_world_grasp`` of the K executed candidates, in the detector's order;
- ``success (K,)`` bool: held; ``targets (K,)`` str: the object each closed on ("" for none);
- ``objects (K,)`` int64: the capture's object id of each (ties an empty close to the object it aimed at).

A round cut by an interruption is rerun whole and its files rewritten; readers keep only the rounds in
``rounds.jsonl``. Numpy and the standard library only.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from ..core.atomic import write_atomic
from ..core.inputs import InputError

__all__ = ["executed_view_files", "finished_rounds", "read_executed_view", "view_objects", "write_executed_view"]

KEYS = ("points", "poses", "success", "targets", "objects")


def write_executed_view(path: str | os.PathLike, points: np.ndarray, poses: np.ndarray, success, targets,
                        objects) -> None:
    """Writes one attempt's file (module docstring) atomically; ``targets``: names or None."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"points": np.asarray(points, np.float32).reshape(-1, 3),
              "poses": np.asarray(poses, np.float32).reshape(-1, 4, 4),
              "success": np.asarray([bool(s) for s in success], bool),
              "targets": np.array(["" if t is None else str(t) for t in targets], dtype=str),
              "objects": np.asarray(objects, np.int64).reshape(-1)}
    k = len(arrays["poses"])
    if not (len(arrays["success"]) == len(arrays["targets"]) == len(arrays["objects"]) == k):
        raise ValueError(f"{path.name}: {k} poses but {len(arrays['success'])} outcomes, {len(arrays['targets'])} "
                         f"targets, {len(arrays['objects'])} object ids")

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())

    write_atomic(path, write, "--out")


def finished_rounds(rounds_jsonl: str | os.PathLike) -> set[int]:
    """The ``index`` of every round line of a run's ``rounds.jsonl``; a line cut by an interruption is left
    out (its round runs again)."""
    done = set()
    for line in Path(rounds_jsonl).read_text().splitlines():
        try:
            done.add(int(json.loads(line)["index"]))
        except (ValueError, KeyError, TypeError):
            continue
    return done


def executed_view_files(dirs, flag: str = "--executed") -> list[tuple[Path, int, int, int]]:
    """``(file, run index, round, attempt)`` of every saved view of a finished round of the run folders
    ``dirs``, in order; a folder that is not such a run is an :class:`InputError` naming it (and ``flag``)."""
    found = []
    for k, d in enumerate(dirs):
        rp, vd = Path(d) / "rounds.jsonl", Path(d) / "views"
        if not rp.is_file() or not vd.is_dir():
            raise InputError(f"{flag} {d}: not a hold_study run with saved views (rounds.jsonl and views/, --save-views)")
        done = finished_rounds(rp)
        for f in sorted(vd.glob("r*_a*.npz")):
            parts = f.stem.split("_")
            if len(parts) != 2 or not all(t[1:].isdigit() for t in parts):
                continue
            r, a = (int(t[1:]) for t in parts)
            if r in done:
                found.append((f, k, r, a))
    return found


def read_executed_view(f: str | os.PathLike) -> dict[str, np.ndarray]:
    """One saved view: its arrays by name (module docstring)."""
    try:
        with np.load(f, allow_pickle=False) as z:
            v = {k: z[k] for k in KEYS}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(f"--executed: {f} is not a saved view ({type(e).__name__})") from None
    k = len(v["poses"])
    if v["points"].ndim != 2 or v["points"].shape[1:] != (3,) or v["poses"].shape[1:] != (4, 4) or \
            not (len(v["success"]) == len(v["targets"]) == len(v["objects"]) == k):
        raise InputError(f"--executed: {f} has arrays of the wrong shapes")
    return v


def view_objects(v: dict) -> np.ndarray:
    """Each executed candidate's object (a :func:`read_executed_view` dict ``v``): the one it closed on, else
    the one another candidate aimed at the same capture segment closed on, else "" (unknown)."""
    targets = [str(t) for t in v["targets"]]
    ids = np.asarray(v["objects"]).tolist()
    segment: dict[int, str] = {}
    for t, o in zip(targets, ids):
        if t:
            segment.setdefault(o, t)
    return np.array([t or segment.get(o, "") for t, o in zip(targets, ids)], dtype=object)
