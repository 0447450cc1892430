"""The detector's settings: one frozen, validated :class:`DetectorConfig`.

It is the command line of ``regnet-infer`` and ``regnet-serve`` (each field is one flag, its bounds and help
from the field's metadata: :func:`regnet.cli.add_config_flags`), the settings of
:class:`~regnet.pipeline.detector.GraspDetector` (``GraspDetector(model, config)``; keywords override
fields), and it is written into every output's metadata (``"detector"`` in the grasp JSON). A bad value
raises :class:`~regnet.core.inputs.InputError` naming the field, whether it came from a flag, a request or
Python.

What is not here is not a setting of the pipeline's steps: the files (weights, hold model), the gripper (its
own config), the capture stages' finer settings (:class:`~regnet.pipeline.capture.CaptureConfig`, of which
only ``workspace_height`` is a flag) and the selection checks' parameters
(:class:`~regnet.pipeline.selection.SelectionConfig`, switched on and off by ``selection``).

This module imports neither torch nor numpy: ``--help`` and argument errors answer at once.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from ..core.defaults import (DEFAULT_BATCH, DEFAULT_KEEP_THRESHOLD, DEFAULT_MIN_HOLD, DEFAULT_TOP_K, DEFAULT_VIEWS,
                             MAX_VIEWS, NMS_ROTATION_DEG, NMS_TRANSLATION, PRECISIONS)
from ..core.inputs import InputError

__all__ = ["DetectorConfig", "FALLBACK_THRESHOLD", "MAX_BATCH", "MAX_SEED", "MAX_TOP_K"]

MAX_TOP_K = 100_000
"""Upper bound of ``top_k`` and ``per_object`` (and of the commands' other counts)."""

MAX_BATCH = 4096
"""Upper bound of ``batch``."""

MAX_SEED = 2**63 - 1
"""Upper bound of ``seed``."""

FALLBACK_THRESHOLD = 0.2
"""The default lower score bound for objects with no grasp above the keep threshold."""


def _number(lo: float, hi: float, help: str, lo_open: bool = False, hi_open: bool = False, optional: bool = False,
            metavar: str | None = None) -> dict:
    return {"kind": "number", "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "help": help,
            "optional": optional, "metavar": metavar}


def _integer(lo: int, hi: int, help: str) -> dict:
    return {"kind": "integer", "lo": lo, "hi": hi, "help": help}


def _switch(help: str, off_flag: str | None = None, on_flag: str | None = None, off_help: str | None = None) -> dict:
    """A bool: ``on_flag`` sets it (default ``--<name>`` where the default is False), ``off_flag`` clears it."""
    return {"kind": "switch", "help": help, "off_flag": off_flag, "on_flag": on_flag, "off_help": off_help}


@dataclass(frozen=True)
class DetectorConfig:
    """Every setting of the detector's steps (capture, network passes, post-processing, hold re-rank).

    ``dataclasses.replace(config, field=value)`` (or :meth:`replace`) gives a validated variant: a call's or a
    request's own ``score_threshold`` or ``seed``.
    """

    views: int = field(default=DEFAULT_VIEWS, metadata=_integer(
        1, MAX_VIEWS, "network passes per tile, each with the tile turned about the table normal "
                      "(more: more distinct grasps, slower)"))
    """Network passes per tile, the tile turned by ``360 / views`` degrees about the table normal between passes
    (the generator views scenes from every azimuth, so each turn is another training-like view)."""
    batch: int = field(default=DEFAULT_BATCH, metadata=_integer(
        1, MAX_BATCH, "network passes per batched forward pass (the same grasps for any value)"))
    """Network passes (tiles x views) per batched forward pass; the grasps are the same for any value, up to
    the rounding of batched matrix products."""
    precision: str = field(default="auto", metadata={
        "kind": "choice", "choices": PRECISIONS,
        "help": "the network's precision: auto (bf16 only where the CPU or GPU runs it natively, else fp32; the "
                "choice and why are in the stages), fp32 or bf16"})
    """``auto``, ``fp32`` or ``bf16`` (:func:`regnet.model.precision.choose_precision`)."""
    score_threshold: float = field(default=DEFAULT_KEEP_THRESHOLD, metadata=_number(
        0, 1, "keep the network's grasps whose score P(y=1) exceeds this (the selection then orders them by its "
              "ranking key, rank_key in the output)", hi_open=True))
    """The grasp-keep threshold on the score P(y=1), in [0, 1); not the network's point threshold c_th
    (:attr:`regnet.model.config.ModelConfig.point_threshold`)."""
    fallback_threshold: float | None = field(default=FALLBACK_THRESHOLD, metadata=_number(
        0, 1, "an object with no grasp above --score-threshold keeps its grasps above this lower bound instead",
        hi_open=True, optional=True))
    """An object none of whose grasps scores above ``score_threshold`` keeps those above this (their scores
    show it); None, or a value not below ``score_threshold``: no such tier."""
    object_fallback: bool = field(default=True, metadata=_switch(
        "an object with no grasp above either threshold gets its best-scored points as extra grasp centres, "
        "and keeps its grasps whatever their score", off_flag="--no-object-fallback",
        off_help="no extra centres or last-resort grasps for objects the network scores low"))
    """Objects none of whose points scores above c_th get their best points as extra centres, and an object with
    no grasp above ``fallback_threshold`` keeps all its grasps (:class:`~regnet.model.network.GroupFallback`)."""
    top_k: int = field(default=DEFAULT_TOP_K, metadata=_integer(1, MAX_TOP_K, "grasps per tile before the view rule"))
    """Grasps per network pass kept by score before the view rule."""
    per_object: int = field(default=0, metadata=_integer(0, MAX_TOP_K, "grasps kept per object after NMS (0 = all)"))
    """Grasps kept per object after NMS (0 = all)."""
    nms: bool = field(default=True, metadata=_switch("per-object non-maximum suppression", off_flag="--no-nms",
                                                     on_flag="--nms", off_help="skip non-maximum suppression"))
    """Per-object non-maximum suppression."""
    nms_translation: float = field(default=NMS_TRANSLATION, metadata=_number(
        0, 1, "NMS: grasps whose origins are closer than this many metres (and within --nms-rotation-deg) are one"))
    """NMS distance between grasp origins, metres (graspnetAPI's 3 cm)."""
    nms_rotation_deg: float = field(default=NMS_ROTATION_DEG, metadata=_number(
        0, 180, "NMS: the angle, degrees, below which two close grasps are one"))
    """NMS angle, degrees (graspnetAPI's 30)."""
    selection: bool = field(default=True, metadata=_switch(
        "rank by the antipodal score of the observed contacts and demote grasps whose hand reaches into space "
        "the camera did not see (regnet.pipeline.selection)", off_flag="--no-selection",
        off_help="the network's order and score: no ranking by the antipodal score of the observed contacts, no "
                 "demotion of grasps whose hand reaches into space the camera did not see or whose observed "
                 "contacts are not antipodal (regnet.pipeline.selection)"))
    """The selection checks (with the detector's :class:`~regnet.pipeline.selection.SelectionConfig`), or the
    network's order."""
    keep_failed: bool = field(default=False, metadata=_switch(
        "also return the grasps that fail the selection's checks, after the others (default: an object with a "
        "grasp that passes them gets only such grasps, one with none its best grasp)"))
    """Also return the grasps that fail the selection's checks, demoted
    (:attr:`~regnet.pipeline.postprocess.PostprocessConfig.keep_failed`)."""
    min_hold: float | None = field(default=DEFAULT_MIN_HOLD, metadata=_number(
        0, 1, "where a hold model runs: drop the grasps it gives a probability of holding below P, and decline an "
              "object none of whose grasps reaches it (0: keep every grasp)", hi_open=True, optional=True,
        metavar="P"))
    """Where a hold model runs, the grasps whose P(held) is below this are dropped, in [0, 1) (the default,
    :data:`~regnet.core.defaults.DEFAULT_MIN_HOLD`, was chosen on ``val``); 0 or None: every grasp. Without a
    hold model it does nothing (the output's ``hold`` stage says so)."""
    max_torque: float | None = field(default=None, metadata=_number(
        0, 100, "the selection's torque check: demote grasps whose estimated gravity torque about the closing axis "
                "exceeds R times what the fingers' torsional friction resists at the hand's grip force (default: off)",
        lo_open=True, optional=True, metavar="R"))
    """The selection's torque check (:attr:`~regnet.pipeline.selection.SelectionConfig.max_torque`,
    :func:`~regnet.pipeline.selection.gravity_torques`), in (0, 100]; None: off."""
    workspace_height: float = field(default=0.35, metadata=_number(
        0, 10, "keep points up to this height above the table, metres", lo_open=True))
    """The capture keeps points up to this height above the support plane, metres
    (:attr:`~regnet.pipeline.capture.CaptureConfig.workspace_height`)."""
    seed: int = field(default=0, metadata=_integer(0, MAX_SEED, "seed of RANSAC and the network's sampling"))
    """Seed of RANSAC and the network's sampling, 0 <= seed < 2**63."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            problem = _problem(f.metadata, v)
            if problem is not None:
                raise InputError(f"{f.name} {problem}, got {v!r}")
            if v is not None and f.metadata["kind"] in ("integer", "number"):
                object.__setattr__(self, f.name, int(v) if f.metadata["kind"] == "integer" else float(v))

    @classmethod
    def problem(cls, name: str, value) -> str | None:
        """What is wrong with ``value`` for the field ``name`` (``"must be ..."``), or None where it is valid:
        the check of :meth:`__post_init__`, for a caller that names the value its own way (a query parameter)."""
        return _problem(cls.__dataclass_fields__[name].metadata, value)

    def replace(self, **changes) -> "DetectorConfig":
        """A validated copy with ``changes`` (field name -> value); unknown names raise InputError."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise InputError(f"unknown detector setting(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes) if changes else self

    def given(self, **values) -> "DetectorConfig":
        """:meth:`replace` with the values that are not None (a call's or a request's unset arguments keep
        the config's)."""
        return self.replace(**{k: v for k, v in values.items() if v is not None})

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON-safe values (the ``"detector"`` of every output)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DetectorConfig":
        """The config of :meth:`to_dict`'s output (missing keys take the defaults; unknown ones raise
        InputError)."""
        if not isinstance(d, Mapping):
            raise InputError(f"a detector config is a mapping of settings, got {type(d).__name__}")
        unknown = sorted(str(k) for k in set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise InputError(f"unknown detector setting(s): {', '.join(unknown)}")
        return cls(**dict(d))


def _problem(m: Mapping[str, Any], v) -> str | None:
    """``"must be ..."`` where ``v`` breaks a field's metadata (its kind and bounds), else None."""
    if v is None and m.get("optional"):
        return None
    kind = m["kind"]
    if kind == "switch":
        return None if isinstance(v, bool) else "must be True or False"
    if kind == "choice":
        return None if v in m["choices"] else f"must be one of {', '.join(m['choices'])}"
    if kind == "integer":
        ok = not isinstance(v, bool) and (isinstance(v, int) or _is_integer(v)) and m["lo"] <= v <= m["hi"]
        return None if ok else f"must be an integer from {m['lo']:,} to {m['hi']:,}"
    lo, hi = m["lo"], m["hi"]
    ok = (not isinstance(v, bool) and isinstance(v, (int, float)) or _is_real(v)) and math.isfinite(float(v))
    ok = ok and (lo < float(v) if m["lo_open"] else lo <= float(v)) and (float(v) < hi if m["hi_open"] else float(v) <= hi)
    span = f"{'(' if m['lo_open'] else '['}{lo:g}, {hi:g}{')' if m['hi_open'] else ']'}"
    return None if ok else f"must be a number in {span}" + (" or None" if m.get("optional") else "")


def _is_integer(v) -> bool:
    """numpy integers, without importing numpy."""
    return type(v).__module__ == "numpy" and hasattr(v, "dtype") and v.dtype.kind in "ui"


def _is_real(v) -> bool:
    """numpy integers and floats, without importing numpy."""
    return type(v).__module__ == "numpy" and hasattr(v, "dtype") and v.dtype.kind in "uif"
