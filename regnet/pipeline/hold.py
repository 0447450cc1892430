"""Which of the detector's first grasps would hold: a model fitted on grasps executed in simulation.

The network's score and the selection's checks judge a grasp by its geometry (no point in the hand,
antipodal contacts). Executed in MuJoCo (``benchmarks.clutter``), regnet's first grasps fail mostly by
slipping during the lift: a grasp far from its object's centre of mass, on a tall or long object, on a
thin edge. :class:`HoldModel` is a logistic model of "held" on what the detector knows of each grasp
from the capture (:data:`HOLD_FEATURES`, :func:`hold_features`), fitted on grasps of the training objects
executed from the same scenes (``python -m benchmarks.hold_study --fit``); :func:`rerank` orders the
detector's first :attr:`HoldModel.rerank` grasps by its probability, best first, and leaves the rest in
the selection's order (the model was fitted on those first grasps only); optionally it drops the grasps
whose probability is below a floor (a robot that would rather stop than try them).

A second kind of hold model is :class:`~regnet.model.holdnet.HoldNet`, a point network trained on the
analytic hold label (``python -m regnet.train_hold``), which :func:`rerank` uses to order every grasp, those
that passed the selection's checks first; beside the weights it is ``<weights stem>.holdnet.pt`` and
:func:`hold_model_path` prefers it.

The logistic model is a small JSON file beside the network's weights (``<weights stem>.hold.json``: it is fitted
for those weights, whose score is one of its features, and for one gripper); :func:`load_hold_model`
reads it without unpickling anything. The detector uses one only when asked
(``GraspDetector.from_pretrained(hold=True)``, ``regnet-infer --hold-model``): the shipped one raised the
first grasp's executed success on the training objects (60% -> 75%) and not on the novel ones, where it
learnt which objects hold rather than which grasps do (docs/simulation.md, "The hold model").
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.defaults import HOLD_MODEL_AUTO
from ..core.inputs import HOLD_MODEL_MAX_BYTES, CheckpointError, InputError, read_json
from ..geometry.grasp_set import GraspSet
from ..geometry.gripper import GripperConfig
from ..model.holdnet import HoldNet, load_hold_net
from .capture import PreparedCapture
from .selection import Ranked, gravity_levers, object_boxes, view_antipodal

__all__ = ["HOLD_FEATURES", "HoldModel", "auto_hold_model_path", "hold_features", "hold_model_for", "hold_model_path",
           "hold_probabilities", "holdnet_path", "load_hold_model", "rerank", "reranked_count"]

HOLD_FEATURES = ("score", "rank_key", "view_antipodal", "lever", "offset", "height", "length", "volume",
                 "closing_points", "object_width", "grip_height", "approach_down", "object_depth")
"""The per-grasp features of :func:`hold_features`, in its columns' order."""


def hold_features(grasps: GraspSet, rank_keys: np.ndarray, capture: PreparedCapture,
                  gripper: GripperConfig) -> np.ndarray:
    """``(n, len(HOLD_FEATURES))`` what the capture tells of each grasp, in :data:`HOLD_FEATURES`' order.

    ``grasps`` are in the capture's world frame (z up, the table at z = 0), with ``object_ids`` of
    ``capture.labels``; metres:

    * ``score`` (the network's P(y=1)), ``rank_key`` (the selection's key), ``view_antipodal`` (the authors'
      antipodal score on the capture's kept points);
    * of the grasp's object (its kept points): ``height`` (highest point), ``length`` (the longer side of
      its points' principal rectangle in the table plane), ``volume`` (that rectangle times the height);
    * ``offset``: distance from the closing centre to the object's estimated centre of mass (its points'
      mean in the table plane, half its height); ``lever``: the horizontal arm of gravity about the closing
      axis (:func:`~regnet.pipeline.selection.gravity_levers`);
    * ``closing_points``: object points between the fingers; ``object_width``, ``object_depth``: their extent
      along the closing axis and along the approach; ``grip_height``: the closing centre's height over the
      object's; ``approach_down``: ``-approach_z``.

    A grasp whose object has no kept point gets zeros for the object's measures.
    """
    n = len(grasps)
    out = np.zeros((n, len(HOLD_FEATURES)))
    if n == 0:
        return out
    col = {name: k for k, name in enumerate(HOLD_FEATURES)}
    pts, labels = capture.points, capture.labels
    out[:, col["score"]] = grasps.scores
    out[:, col["rank_key"]] = rank_keys
    out[:, col["view_antipodal"]] = view_antipodal(pts, grasps, gripper)
    out[:, col["lever"]] = gravity_levers(grasps, pts, labels)
    lo, hi = (np.asarray(b, float) for b in gripper.boxes()["closing"])
    cc = grasps.closing_centers
    for k, (com, length, volume) in object_boxes(pts, labels, grasps.object_ids).items():
        P = pts[labels == k]
        h = 2.0 * float(com[2])
        for j in np.flatnonzero(grasps.object_ids == k):
            local = (P - grasps.origins[j]) @ grasps.rotations[j]
            inside = np.all((local > lo) & (local < hi), axis=1)
            L = local[inside]
            out[j, col["height"]], out[j, col["length"]] = h, length
            out[j, col["volume"]] = volume
            out[j, col["offset"]] = float(np.linalg.norm(com - cc[j]))
            out[j, col["closing_points"]] = float(inside.sum())
            out[j, col["object_width"]] = float(np.ptp(L[:, 1])) if len(L) else 0.0
            out[j, col["object_depth"]] = float(np.ptp(L[:, 0])) if len(L) else 0.0
            out[j, col["grip_height"]] = float(cc[j, 2] / max(h, 1e-3))
            out[j, col["approach_down"]] = float(-grasps.rotations[j][2, 0])
    return out


@dataclass(frozen=True)
class HoldModel:
    """A logistic model of P(held) on :data:`HOLD_FEATURES` (standardised), and how many of the detector's
    first grasps it re-ranks."""

    mean: tuple[float, ...]
    """Each feature's mean over the fitting data (the standardisation)."""
    std: tuple[float, ...]
    """Each feature's standard deviation over the fitting data (> 0)."""
    weights: tuple[float, ...]
    """The logistic weight of each standardised feature."""
    bias: float
    rerank: int = 8
    """How many of the detector's first grasps are re-ranked (those the model was fitted on)."""
    features: tuple[str, ...] = HOLD_FEATURES
    """The features' names, in order (a file with other names is refused)."""
    gripper: dict | None = None
    """The :class:`~regnet.geometry.gripper.GripperConfig` (as a dict) of the executed grasps it was fitted on;
    the detector uses the model only with that gripper (None: unknown, any gripper)."""
    fitted_on: dict = field(default_factory=dict, compare=False)
    """What the model was fitted on (runs, object set, counts, cross-validated figures), for the record."""

    def __post_init__(self) -> None:
        F = len(self.features)
        if tuple(self.features) != HOLD_FEATURES:
            raise ValueError(f"features must be {HOLD_FEATURES}, got {tuple(self.features)}")
        for name in ("mean", "std", "weights"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (F,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be {F} finite numbers")
        if not np.all(np.asarray(self.std, float) > 0):
            raise ValueError("std must be > 0")
        if not np.isfinite(self.bias):
            raise ValueError("bias must be finite")
        if isinstance(self.rerank, bool) or not isinstance(self.rerank, int) or self.rerank < 1:
            raise ValueError(f"rerank must be a positive integer, got {self.rerank!r}")
        if self.gripper is not None:
            GripperConfig.from_dict(self.gripper)  # ValueError / TypeError naming what is wrong

    def fits(self, gripper: GripperConfig) -> bool:
        """Whether the model was fitted for ``gripper`` (or for an unknown one)."""
        return self.gripper is None or GripperConfig.from_dict(self.gripper) == gripper

    def probability(self, X: np.ndarray) -> np.ndarray:
        """``(n,)`` P(held) of rows ``X`` ``(n, F)`` of :func:`hold_features`."""
        z = (np.asarray(X, float) - np.asarray(self.mean)) / np.asarray(self.std)
        a = z @ np.asarray(self.weights) + self.bias
        return 1.0 / (1.0 + np.exp(-np.clip(a, -30.0, 30.0)))

    def to_dict(self) -> dict:
        return {"features": list(self.features), "mean": list(self.mean), "std": list(self.std),
                "weights": list(self.weights), "bias": self.bias, "rerank": self.rerank, "gripper": self.gripper,
                "fitted_on": self.fitted_on}

    @classmethod
    def from_dict(cls, d: dict) -> "HoldModel":
        def numbers(key):  # a list of JSON numbers: not a string of digits, not bools
            v = d[key]
            if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                raise ValueError(f"{key} must be a list of numbers, got {type(v).__name__}")
            return tuple(float(x) for x in v)

        r = d["rerank"]
        if isinstance(r, bool) or not (isinstance(r, int) or (isinstance(r, float) and r.is_integer())):
            raise ValueError(f"rerank must be an integer, got {r!r}")
        return cls(mean=numbers("mean"), std=numbers("std"),
                   weights=numbers("weights"), bias=float(d["bias"]), rerank=int(r),
                   features=tuple(d["features"]), gripper=None if d.get("gripper") is None else dict(d["gripper"]),
                   fitted_on=dict(d.get("fitted_on", {})))


def hold_model_path(weights: str | os.PathLike) -> Path:
    """The hold model's file for the network weights ``weights``, beside them: ``<stem>.holdnet.pt`` (a
    :class:`~regnet.model.holdnet.HoldNet`) where there is one, else ``<stem>.hold.json`` (a :class:`HoldModel`)."""
    net = holdnet_path(weights)
    return net if net.exists() else net.with_name(Path(weights).stem + ".hold.json")


def holdnet_path(weights: str | os.PathLike) -> Path:
    """Where the HoldNet fitted for the weights ``weights`` lies: ``<stem>.holdnet.pt`` beside them."""
    p = Path(weights)
    return p.with_name(p.stem + ".holdnet.pt")


def auto_hold_model_path(weights: str | os.PathLike) -> Path | None:
    """The hold model the detector uses by default with the weights ``weights``
    (:data:`~regnet.core.defaults.HOLD_MODEL_AUTO`): the HoldNet file beside them (``<stem>.holdnet.pt``),
    or None where there is none. A logistic :class:`HoldModel` is used only when named: the default floor
    (:data:`~regnet.core.defaults.DEFAULT_MIN_HOLD`) was chosen for a HoldNet."""
    net = holdnet_path(weights)
    return net if net.is_file() else None


def hold_model_for(weights: str | os.PathLike, hold: "bool | str | os.PathLike | None") -> Path | None:
    """The hold-model file a ``hold`` setting names for the weights ``weights``: ``"auto"``
    (:data:`~regnet.core.defaults.HOLD_MODEL_AUTO`) the HoldNet beside them where there is one
    (:func:`auto_hold_model_path`), True the hold model beside them (:func:`hold_model_path`; CheckpointError
    where there is none), a path that file, False or None none."""
    if isinstance(hold, str) and hold == HOLD_MODEL_AUTO:
        return auto_hold_model_path(weights)
    if hold is False or hold is None:
        return None
    if hold is True:
        hp = hold_model_path(weights)
        if not hp.exists():
            raise CheckpointError(f"no hold model beside the weights {weights} (expected {hp})")
        return hp
    return Path(hold)


def load_hold_model(path: str | os.PathLike) -> "HoldModel | HoldNet":
    """Reads a hold model: a :class:`~regnet.model.holdnet.HoldNet` file (``.pt``) or a :class:`HoldModel`
    JSON file (CheckpointError naming it if it is unreadable or malformed)."""
    p = Path(path)
    if p.suffix == ".pt":
        return load_hold_net(p)
    try:  # a regular file of at most 1 MiB and bounded nesting (no FIFO, /dev/zero or 100,000-deep JSON)
        d = read_json(p, "--hold-model", max_bytes=HOLD_MODEL_MAX_BYTES, what="hold model")  # fitted_on may be long
    except InputError as e:
        raise CheckpointError(f"{e} (not a hold model)") from None
    try:
        return HoldModel.from_dict(d)
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise CheckpointError(f"{p}: not a hold model ({type(e).__name__}: {str(e)[:120]})") from None


def reranked_count(model: "HoldModel | HoldNet", n: int) -> int:
    """How many of ``n`` grasps ``model`` re-orders: a HoldModel its first ``rerank`` (those it was fitted
    on), a HoldNet all of them (it was trained on grasps anywhere on the objects)."""
    return min(n, model.rerank) if isinstance(model, HoldModel) else n


def hold_probabilities(model: "HoldModel | HoldNet", grasps: GraspSet, rank_keys: np.ndarray,
                       capture: PreparedCapture, gripper: GripperConfig) -> np.ndarray:
    """``(n,)`` P(held) of ``grasps`` (world frame, with ``object_ids``) by ``model``."""
    if isinstance(model, HoldModel):
        return model.probability(hold_features(grasps, rank_keys, capture, gripper))
    return model.probabilities(capture.points, grasps.poses)


def rerank(ranked: Ranked, capture: PreparedCapture, gripper: GripperConfig, model: "HoldModel | HoldNet",
           min_probability: float | None = None) -> tuple[Ranked, np.ndarray]:
    """Every grasp's P(held), and the grasps re-ordered by it, then, with ``min_probability``, only those whose
    P(held) is at least that. A :class:`HoldModel` orders the first ``model.rerank`` grasps of ``ranked`` (world
    frame, with ``object_ids``) by it, best first (ties: the selection's order), the rest as they were; a
    :class:`~regnet.model.holdnet.HoldNet` orders them all: those that passed the selection's checks first
    (seen-free hand, antipodal contacts in view: its input shows neither what the camera did not see nor
    the normals), each group by P(held).

    Returns:
        ``(ranked, p_hold)``: the re-ordered grasps, keys and checks' flags, and ``(n,)`` their P(held).
    """
    n = len(ranked.grasps)
    if n == 0:
        return ranked, np.zeros(0)
    k = reranked_count(model, n)
    p = hold_probabilities(model, ranked.grasps, ranked.rank_keys, capture, gripper)
    if isinstance(model, HoldModel):
        order = np.concatenate([np.lexsort((np.arange(k), -p[:k])), np.arange(k, n)])
    else:
        passed = np.ones(n, bool) if ranked.passed is None else np.asarray(ranked.passed, bool)
        order = np.lexsort((np.arange(n), -p, ~passed))
    if min_probability is not None:
        order = order[p[order] >= min_probability]
    passed = None if ranked.passed is None else ranked.passed[order]
    return Ranked(ranked.grasps[order], ranked.rank_keys[order], passed), p[order]
