"""The one post-processing pipeline: from the network's passes to the grasps a user gets.

:class:`regnet.pipeline.detector.GraspDetector` (``python -m regnet.infer``), the top-k
figures of ``regnet.evaluate`` and the processing time of ``benchmarks.timing``
all run these steps, in this order (:func:`postprocess`; each step is a small
function of its own):

1. per network pass, the grasps whose score P(y=1) exceeds the keep floor
   (:attr:`PostprocessConfig.network_threshold`; skipped with
   ``last_resort``: the tiers of step 4 decide), the best ``top_k``, moved to
   the world frame (:func:`keep_passes`);
2. the view rule against the capture's kept points (:func:`~regnet.geometry.rules.view_valid`:
   no observed point in the palm or fingers, at least ``min_closing_points`` points
   between the fingers, fingertips above the table; the authors' ``dataset_utils/eval_score``);
3. each grasp's object (:func:`assign_objects`); a grasp that closes on no object point is dropped;
4. each object's best score tier (:func:`keep_best_tier`: above ``keep_threshold``, else above
   ``fallback_threshold``, else, with ``last_resort``, all of them);
5. optionally only some objects (:func:`keep_objects`);
6. selection (:func:`regnet.pipeline.selection.rank`): the grasps ordered by the ranking key, demoting those whose
   hand reaches into unseen space or whose observed contacts are not antipodal; without selection the key
   is the score; unless ``keep_failed``, an object with a grasp that passes both checks keeps only such
   grasps (:func:`passed_or_object_has_none`);
7. per-object NMS by the key (:func:`per_object_nms`), the best ``per_object`` of each object, and the
   survivors' hands checked once more against the kept points at full resolution
   (:func:`nms_and_hand_check`); unless ``keep_failed``, an object none of whose grasps passed keeps its
   best (:func:`first_of_each_object`);
8. with a hold model, the grasps re-ordered by its P(held) and, with ``min_hold``, those below it dropped
   (:func:`regnet.pipeline.hold.rerank`).

Steps 1-5 are :func:`candidates`, 6-8 :func:`finish`. The score (``GraspSet.scores``) stays the
network's P(y=1) throughout; the ranking key travels beside it (:class:`~regnet.pipeline.selection.Ranked`).

Every rule that orders or drops the detector's grasps is one of these steps: a new ranking rule belongs
here, as a step of its own, with its setting in :class:`PostprocessConfig` (and, where a user sets it, in
:class:`~regnet.pipeline.config.DetectorConfig`). Before them, the network orders each pass's grasps by its
score (:meth:`regnet.model.network.RegNet.detect`); after them, a robot's policy may skip grasps that repeat
a failure (the simulation's :mod:`datagen.sim.policy`), which is no part of detection.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from ..core.defaults import DEFAULT_KEEP_THRESHOLD, DEFAULT_TOP_K, NMS_ROTATION_DEG, NMS_TRANSLATION
from ..core.inputs import InputError
from ..geometry.grasp_set import GraspSet
from ..geometry.gripper import GripperConfig
from ..geometry.rules import gripper_counts, hand_above_table, hand_free, hand_lowest_z, view_valid
from .capture import STRUCTURE, TABLE, PreparedCapture
from .config import FALLBACK_THRESHOLD
from .hold import rerank, reranked_count
from .selection import Ranked, SelectionConfig, SelectionFeatures, rank, selection_features

__all__ = ["DEFAULT_KEEP_THRESHOLD", "FALLBACK_THRESHOLD", "NetworkPass", "PostprocessConfig", "assign_objects",
           "back_off", "candidates", "finish", "keep_best_tier", "keep_objects", "keep_passes", "nms_and_hand_check", "object_mask",
           "per_object_nms", "postprocess", "view_rule", "view_valid"]


BACKOFF_CLEARANCE = 0.002
"""How far above the table a backed-off grasp's lowest hand corner ends, metres (:func:`back_off`)."""


@dataclass(frozen=True)
class PostprocessConfig:
    """Settings of :func:`postprocess` (thresholds on the score P(y=1), lengths in metres)."""

    keep_threshold: float = DEFAULT_KEEP_THRESHOLD
    """Grasps scoring above it are kept (the paper's 0.5). Not the point threshold c_th
    (:attr:`regnet.model.config.ModelConfig.point_threshold`)."""
    fallback_threshold: float | None = FALLBACK_THRESHOLD
    """An object none of whose grasps scores above ``keep_threshold`` keeps those above this lower bound
    instead; None (or a value not below ``keep_threshold``): no such tier."""
    last_resort: bool = True
    """An object with no grasp above either threshold keeps all its grasps, whatever their score (the
    detector's :class:`~regnet.model.network.GroupFallback`); False: grasps at or below the lower threshold
    are dropped in step 1."""
    top_k: int = DEFAULT_TOP_K
    """Grasps kept per network pass, best score first, before the view rule."""
    min_closing_points: int = 16
    """The view rule's count of observed points between the fingers."""
    per_object: int = 0
    """Grasps kept per object after NMS (0 = all)."""
    nms: bool = True
    """Per-object non-maximum suppression."""
    nms_translation: float = NMS_TRANSLATION
    """NMS distance between grasp origins, metres (graspnetAPI's)."""
    nms_rotation_deg: float = NMS_ROTATION_DEG
    """NMS angle, degrees (graspnetAPI's)."""
    max_backoff: float = 0.03
    """Step 2: a grasp whose hand reaches below the table is moved back along its approach until every hand
    corner is :data:`BACKOFF_CLEARANCE` above it, when that takes at most this far, metres (0: such grasps
    are dropped, as before 2026-12-17)."""
    selection: SelectionConfig | None = SelectionConfig()
    """The selection checks' settings, or None for the network's order (the key is then the score)."""
    min_hold: float | None = None
    """Step 8, with a hold model: the grasps whose P(held) is below this are dropped (None: every grasp)."""
    keep_failed: bool = False
    """Whether grasps that fail the selection's checks are returned (demoted). False (the default since
    2026-12-18): an object with a grasp that passes both checks gets only such grasps, and an object with
    none gets its best one (the capture stage's objects each keep a grasp). On 80 views of the novel split the
    grasps that passed were mesh-collision-free in 92% of cases and those that failed in 58% (docs/experiments.md);
    True: every grasp, the failed ones after the others (before 2026-12-18)."""

    def __post_init__(self) -> None:
        for name in ("keep_threshold", "fallback_threshold"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and 0.0 <= v < 1.0):
                raise ValueError(f"{name} must be in [0, 1), got {v!r}")
        for name, lo in (("top_k", 1), ("min_closing_points", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        for name in ("nms_translation", "nms_rotation_deg", "max_backoff"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.min_hold is not None and not (np.isfinite(self.min_hold) and 0.0 <= self.min_hold < 1.0):
            raise ValueError(f"min_hold must be in [0, 1) or None, got {self.min_hold!r}")

    @property
    def lower_threshold(self) -> float | None:
        """The fallback tier's bound, or None where there is none (unset, or not below ``keep_threshold``)."""
        fb = self.fallback_threshold
        return fb if fb is not None and fb < self.keep_threshold else None

    @property
    def network_threshold(self) -> float:
        """The lowest score any grasp can be kept with (what the network's ``detect`` keeps grasps above)."""
        fb = self.lower_threshold
        return float(self.keep_threshold if fb is None else fb)

    @property
    def tiers(self) -> bool:
        """Whether step 4 can change anything (a fallback tier, or the last resort)."""
        return self.lower_threshold is not None or self.last_resort


class NetworkPass(NamedTuple):
    """One network pass's grasps and where they go."""

    grasps: GraspSet
    """The pass's grasps in its input's frame, scores P(y=1)."""
    T_world_pass: np.ndarray
    """``(4, 4)`` the pass's input frame -> world."""


def keep_passes(passes: Sequence[NetworkPass], cfg: PostprocessConfig, gripper: GripperConfig) -> GraspSet:
    """Step 1: each pass's grasps above :attr:`~PostprocessConfig.network_threshold` (all of them with
    ``last_resort``), its best ``top_k``, in the world frame, concatenated in pass order."""
    out = []
    for gs, T in passes:
        if not cfg.last_resort:
            gs = gs[gs.scores > cfg.network_threshold]
        out.append(gs.top_k(cfg.top_k).transform(T))
    return (GraspSet.concatenate(out) if out else GraspSet.empty(gripper)).for_gripper(gripper)  # the checking hand's


def assign_objects(world: np.ndarray, labels: np.ndarray, grasps: GraspSet, gripper: GripperConfig) -> np.ndarray:
    """``(n,)`` int: for each grasp (world frame) the object label with the most points in its closing
    area, 0 where it holds no object point."""
    n = len(grasps)
    K = int(labels.max(initial=0))
    if n == 0 or K == 0:
        return np.zeros(n, dtype=np.int64)
    counts = np.stack([gripper_counts(world[labels == k], grasps, gripper, ("closing",))["closing"]
                       for k in range(1, K + 1)], axis=1)
    return np.where(counts.max(axis=1) > 0, counts.argmax(axis=1) + 1, 0)


def keep_best_tier(grasps: GraspSet, threshold: float, fallback: float | None) -> tuple[GraspSet, int, int]:
    """Each object's grasps of its best tier: those scoring above ``threshold`` where it has any, else
    those above ``fallback`` (None: no such tier), else all of them. Returns the grasps (order kept), the
    number of objects served below ``threshold`` and of those served below ``fallback`` too."""
    s, ids = grasps.scores, grasps.object_ids
    tier = np.zeros(len(grasps), dtype=np.int64)
    if fallback is not None:
        tier[s > fallback] = 1
    tier[s > threshold] = 2
    uniq, inv = np.unique(ids, return_inverse=True)
    best = np.zeros(len(uniq), dtype=np.int64)
    np.maximum.at(best, inv, tier)
    return grasps[tier == best[inv]], int((best < 2).sum()), int((best == 0).sum())


def keep_objects(grasps: GraspSet, objects, num_objects: int, flag: str = "objects") -> GraspSet:
    """The grasps on the object ids ``objects``; InputError naming ``flag`` for an id the capture lacks."""
    return grasps[object_mask(grasps, objects, num_objects, flag)]


def object_mask(grasps: GraspSet, objects, num_objects: int, flag: str = "objects") -> np.ndarray:
    """``(n,)`` bool: the grasps on the object ids ``objects`` (InputError as :func:`keep_objects`)."""
    want = sorted(set(int(v) for v in objects))
    unknown = [k for k in want if not 1 <= k <= num_objects]
    if unknown:
        raise InputError(f"{flag} {unknown}: not found; this capture has objects 1..{num_objects}")
    return np.isin(grasps.object_ids, want)


def _keyed(grasps: GraspSet, keys: np.ndarray, op) -> np.ndarray:
    """The indices into ``grasps`` of what ``op`` keeps, in its order, where ``op`` is a GraspSet operation
    that orders or thins by score (sort, top_k, nms) and should order by ``keys`` instead."""
    tagged = grasps.with_scores(keys).with_object_ids(np.arange(len(grasps)))
    return op(tagged).object_ids.astype(np.int64)


def per_object_nms(ranked: Ranked, per_object: int, translation: float = NMS_TRANSLATION,
                   rotation_deg: float = NMS_ROTATION_DEG) -> Ranked:
    """NMS by the ranking key within each object (grasps on different objects never suppress each other),
    then the best ``per_object`` of each (0 = all), merged best first (by the key; ties in object order)."""
    g, keys = ranked.grasps, ranked.rank_keys
    ids = g.object_ids
    rot = float(np.deg2rad(rotation_deg))
    picked = []
    for k in np.unique(ids):
        at = np.flatnonzero(ids == k)
        kept = at[_keyed(g[at], keys[at], lambda t: t.nms(translation, rot))]
        picked.append(kept[: per_object] if per_object > 0 else kept)
    if not picked:
        return ranked
    idx = np.concatenate(picked)
    idx = idx[_keyed(g[idx], keys[idx], lambda t: t.sort())]
    return _take(ranked, idx)


def _take(r: Ranked, idx: np.ndarray) -> Ranked:
    return Ranked(r.grasps[idx], r.rank_keys[idx], None if r.passed is None else r.passed[idx],
                  None if r.hold_probabilities is None else r.hold_probabilities[idx])


def nms_and_hand_check(ranked: Ranked, structure: np.ndarray, gripper: GripperConfig,
                       cfg: PostprocessConfig) -> tuple[Ranked, int]:
    """Step 7: per-object NMS (when ``cfg.nms``), and the hand against the kept points at full resolution
    (the 4 mm voxel means can hide a thin gap). The check costs about 0.4 ms per grasp on a 1280 x 720
    capture, so it runs on the NMS survivors: a survivor that fails is dropped (with every identical grasp)
    and NMS runs again without it, so a grasp it had suppressed can take its place. Returns the grasps, best
    first by the key, and how many failed."""
    if not cfg.nms:
        g = ranked.grasps
        ok = hand_free(structure, g, gripper) if len(g) else np.ones(0, dtype=bool)
        kept = _take(ranked, np.flatnonzero(ok))
        return _take(kept, _keyed(kept.grasps, kept.rank_keys, lambda t: t.sort())), int((~ok).sum())
    rejected = 0
    while True:
        kept = per_object_nms(ranked, cfg.per_object, cfg.nms_translation, cfg.nms_rotation_deg)
        ok = hand_free(structure, kept.grasps, gripper) if len(kept.grasps) else np.ones(0, dtype=bool)
        if ok.all():
            return kept, rejected
        rejected += int((~ok).sum())
        rows = lambda r: r.grasps.with_scores(r.rank_keys).array  # noqa: E731 - a grasp and its key
        bad = {row.tobytes() for row in rows(kept)[~ok]}
        ranked = _take(ranked, np.flatnonzero([row.tobytes() not in bad for row in rows(ranked)]))


def back_off(grasps: GraspSet, gripper: GripperConfig, table_z: float = 0.0, max_backoff: float = 0.03,
             clearance: float = BACKOFF_CLEARANCE) -> GraspSet:
    """Step 2's repair: each grasp whose hand reaches below the table plane ``z = table_z``
    (:func:`~regnet.geometry.rules.hand_above_table`) and whose approach points down is moved back along
    its approach until its lowest hand corner is ``clearance`` above the plane, if that is at most
    ``max_backoff`` metres; the others are returned as they are (the view rule then drops those still
    below). The network places its grasps on low objects (a pen, a marker, the edge of a flat box) as deep
    as on tall ones, into the table; backed off, the fingers close on the object nearer their tips.
    Scores are unchanged (the network scored the deeper pose; the selection then judges the new one).
    Departs from the authors' pipeline, which drops such grasps (``max_backoff = 0``)."""
    if len(grasps) == 0 or max_backoff <= 0.0:
        return grasps
    zmin = hand_lowest_z(grasps, gripper)
    down = -grasps.approach[:, 2]
    fix = np.flatnonzero((zmin <= table_z) & (down > 0.1))
    if not len(fix):
        return grasps
    s = (table_z + clearance - zmin[fix]) / down[fix]  # distance back along the approach
    ok = s <= max_backoff
    origins = np.array(grasps.origins)
    origins[fix[ok]] -= s[ok, None] * grasps.approach[fix[ok]]
    return grasps.with_origins(origins)


def view_rule(capture: PreparedCapture, grasps: GraspSet, gripper: GripperConfig, table_z: float | None = 0.0,
              min_closing_points: int = 16) -> np.ndarray:
    """Step 2, ``(n,)`` bool: :func:`~regnet.geometry.rules.view_valid` against the capture's kept points, with
    the support plane judged as a plane where one is known (``table_z``): no hand corner below it
    (:func:`~regnet.geometry.rules.hand_above_table`), and its own points (label ``TABLE``, within the
    capture's ``object_min_height`` of it) are no obstacle. Their depth noise would otherwise fill the
    fingertips of every grasp that reaches down beside a low object; the closing area still counts them."""
    if table_z is None:
        return view_valid(capture.points, grasps, gripper, None, min_closing_points)
    obstacles = capture.points[capture.labels != TABLE]
    return (view_valid(capture.points, grasps, gripper, table_z, min_closing_points, obstacles)
            & hand_above_table(grasps, gripper, table_z))


def candidates(passes: Sequence[NetworkPass], capture: PreparedCapture, gripper: GripperConfig,
               cfg: PostprocessConfig = PostprocessConfig(), table_z: float | None = 0.0, objects=None,
               stages: dict | None = None) -> GraspSet:
    """Steps 1-5: the view-valid grasps on objects (world frame, with ``object_ids``), in pass order.

    Args:
        passes: the network's passes.
        capture: the prepared capture (its kept points judge the view rule, its labels the objects).
        gripper: the gripper of the checks.
        cfg: the settings.
        table_z: the table's height in the world frame (0), or None where no table is known (a segmented
            object: the fingertip rule is then skipped).
        objects: only grasps on these object ids (None: all).
        stages: a dict to which the counts are added (``network_grasps``, ``after_view_rule``, ``on_objects``,
            and with the
            tiers ``fallback_objects``, ``last_resort_objects``).
    """
    st = {} if stages is None else stages
    g = keep_passes(passes, cfg, gripper)
    st["network_grasps"] = len(g)
    if table_z is not None:
        g = back_off(g, gripper, table_z, cfg.max_backoff)
    g = g[view_rule(capture, g, gripper, table_z, cfg.min_closing_points)]
    st["after_view_rule"] = len(g)
    ids = assign_objects(capture.points, capture.labels, g, gripper)
    g = g.with_object_ids(ids)[ids > 0]
    st["on_objects"] = len(g)
    if cfg.tiers:
        g, st["fallback_objects"], st["last_resort_objects"] = keep_best_tier(g, cfg.keep_threshold,
                                                                               cfg.lower_threshold)
    if objects is not None:
        g = keep_objects(g, objects, capture.num_objects)
    return g


def finish(grasps: GraspSet, capture: PreparedCapture, points: np.ndarray, gripper: GripperConfig,
           cfg: PostprocessConfig = PostprocessConfig(), T_world_camera: np.ndarray | None = None,
           features: SelectionFeatures | None = None, stages: dict | None = None, hold=None) -> Ranked:
    """Steps 6-8 on :func:`candidates`' grasps: selection with ``cfg.selection`` (None: the key is the
    score), per-object NMS by the key, the full-resolution hand check and, with a ``hold`` model
    (:class:`~regnet.pipeline.hold.HoldModel` or :class:`~regnet.model.holdnet.HoldNet`), the re-rank by
    P(held) (:func:`regnet.pipeline.hold.rerank`), without the grasps below ``cfg.min_hold``.

    Args:
        points: ``(N, 3)`` the capture's input points at full resolution in the world frame, in the order
            of ``capture.point_labels`` (the seen-free check's rays, and the final hand check's obstacles:
            those labelled objects, table or structure).
        T_world_camera: the camera's pose, or None where unknown (the seen-free check is then skipped).
        features: the grasps' :func:`~regnet.pipeline.selection.selection_features`, if already computed (the same
            for every selection with the same measuring settings).
        stages: a dict to which ``selection_passed`` and ``full_resolution_rejects`` are added (with a hold
            model also ``hold_reranked``, and with ``cfg.min_hold`` ``hold_dropped`` and ``objects_declined``, the
            ids of the objects none of whose grasps reached the floor).

    Returns:
        :class:`~regnet.pipeline.selection.Ranked`: the grasps best first (scores P(y=1)), their ranking keys,
        whether each passed the selection's checks (None without selection) and their P(held) (None without
        a hold model).
    """
    st = {} if stages is None else stages
    ranked = _select_and_check(grasps, capture, points, gripper, cfg, T_world_camera, features, st)
    if hold is None:
        if cfg.min_hold is not None:
            raise InputError("min_hold needs a hold model")
        return ranked
    n = len(ranked.grasps)
    st["hold_reranked"] = reranked_count(hold, n)
    before = np.unique(ranked.grasps.object_ids)
    ranked, p_hold = rerank(ranked, capture, gripper, hold, cfg.min_hold)
    if cfg.min_hold is not None:
        st["hold_dropped"] = n - len(ranked.grasps)
        # the objects the detector says it cannot hold: every grasp of theirs was below the floor
        st["objects_declined"] = np.setdiff1d(before, ranked.grasps.object_ids).astype(int).tolist()
    return ranked._replace(hold_probabilities=p_hold)


def _select_and_check(grasps: GraspSet, capture: PreparedCapture, points: np.ndarray, gripper: GripperConfig,
                      cfg: PostprocessConfig, T_world_camera: np.ndarray | None, features: SelectionFeatures | None,
                      st: dict) -> Ranked:
    """Steps 6-7 of :func:`finish`: selection, NMS and the full-resolution hand check."""
    sel = cfg.selection
    if sel is not None:
        if features is None:
            features = selection_features(grasps, points, gripper, T_world_camera, sel, normal_points=capture.points,
                                          normal_labels=None if sel.max_lever is None and sel.max_torque is None
                                          else capture.labels)
        ranked = rank(grasps, features, sel)
        st["selection_passed"] = int(ranked.passed.sum())
    else:
        ranked = Ranked(grasps, np.array(grasps.scores), None)
    structure = points[(capture.point_labels >= STRUCTURE) & (capture.point_labels != TABLE)]
    if sel is None or cfg.keep_failed:
        ranked, st["full_resolution_rejects"] = nms_and_hand_check(ranked, structure, gripper, cfg)
        return ranked
    every = ranked
    ranked, st["full_resolution_rejects"] = nms_and_hand_check(
        _take(every, np.flatnonzero(passed_or_object_has_none(every))), structure, gripper, cfg)
    ids = every.grasps.object_ids
    lost = np.setdiff1d(ids, ranked.grasps.object_ids)  # every passing grasp of these failed the full-res check
    if len(lost):
        spare, rej = nms_and_hand_check(_take(every, np.flatnonzero(~every.passed & np.isin(ids, lost))), structure,
                                        gripper, cfg)
        st["full_resolution_rejects"] += rej
        ranked = _merge(ranked, spare)
    ranked = _take(ranked, np.flatnonzero(ranked.passed | first_of_each_object(ranked.grasps.object_ids)))
    st["objects_without_passing_grasp"] = int((~ranked.passed).sum())  # each served by its best grasp
    return ranked


def _merge(a: Ranked, b: Ranked) -> Ranked:
    """Two ranked lists as one, best key first (ties: ``a``'s first)."""
    keys = np.concatenate([a.rank_keys, b.rank_keys])
    both = Ranked(GraspSet.concatenate([a.grasps, b.grasps]), keys, np.concatenate([a.passed, b.passed]))
    return _take(both, np.argsort(-keys, kind="stable"))


def passed_or_object_has_none(ranked: Ranked) -> np.ndarray:
    """``(n,)`` bool: the grasps that passed the selection's checks, and every grasp of an object none of
    whose grasps passed (those are thinned to the object's best by :func:`first_of_each_object` after NMS
    and the full-resolution hand check, so that a rejected one is replaced by the next; an object whose every
    passing grasp fails that check is served the same way by its failing ones, in :func:`finish`)."""
    ids = ranked.grasps.object_ids
    served = np.unique(ids[ranked.passed])
    return ranked.passed | ~np.isin(ids, served)


def first_of_each_object(ids: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: the first occurrence of each object id (the best, in a list ordered best first)."""
    first = np.zeros(len(ids), dtype=bool)
    if len(ids):
        first[np.unique(ids, return_index=True)[1]] = True
    return first


def postprocess(passes: Sequence[NetworkPass], capture: PreparedCapture, points: np.ndarray,
                gripper: GripperConfig, cfg: PostprocessConfig = PostprocessConfig(),
                T_world_camera: np.ndarray | None = None, table_z: float | None = 0.0,
                objects=None, hold=None) -> tuple[Ranked, dict]:
    """The whole pipeline (the module's steps 1-8; arguments as :func:`candidates` and :func:`finish`).

    Returns:
        ``(ranked, stages)``: the grasps in the world frame best first with their ranking keys
        (:class:`~regnet.pipeline.selection.Ranked`), and each step's counts.
    """
    st: dict = {}
    g = candidates(passes, capture, gripper, cfg, table_z, objects, st)
    ranked = finish(g, capture, points, gripper, cfg, T_world_camera, stages=st, hold=hold)
    st["kept"] = len(ranked.grasps)
    return ranked, st
