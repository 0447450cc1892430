"""Grasp selection: which of the network's grasps a robot should try first.

The network's score (the RN's P(y=1)) knows only the sampled input cloud.
Checks against the capture itself, from the observed points and the
camera they were seen from, decide which grasps go first:

* **seen-free hand**: every sample of the palm and fingers lies in space the
  camera saw empty, i.e. not behind the observed surface along the camera's
  rays (:func:`hidden_fraction`). A hand that reaches into unseen space, such
  as the far finger behind an object, may close on a hidden surface: on
  held-out generator views this was the main cause of a first grasp that
  collides with the complete scene.
* **antipodal contacts in view**: the authors' antipodal score of the grasp
  computed from the observed points between the fingers and normals estimated
  from the capture (:func:`view_antipodal`), at least
  :attr:`SelectionConfig.min_antipodal`.

* **short lever** (opt-in, :attr:`SelectionConfig.max_lever`; where the
  objects are known, z up): the horizontal arm of gravity about the closing
  axis, from the object's estimated centre of mass (its observed points' mean
  in the table plane, half its height; :func:`gravity_levers`). The fingers'
  friction must resist that torque; executed in MuJoCo, grasps on a hammer's
  handle slip out during the lift. Off by default: it did not carry over from
  the training objects to the novel ones (docs/simulation.md).
* **torque** (opt-in, :attr:`SelectionConfig.max_torque`; where the objects
  are known): the torque of the object's estimated weight about the closing
  axis (:func:`gravity_torques`: a density times its observed box, times the
  lever), in multiples of what the fingers' torsional friction resists at the
  hand's grip force. The lever alone treats a pencil and a drill alike; heavy
  objects slip from grasps far from their centre of mass and light ones do not.

The grasps are then ranked by a key that mixes the network's score with the
antipodal score in view, ``(1 - w) * score + w * view_antipodal`` with
``w`` = :attr:`SelectionConfig.antipodal_weight`, and grasps that fail a
check keep their place in the output but are demoted: their key is multiplied
by :attr:`SelectionConfig.demote` (0.5). The key is returned beside the grasps
(:class:`Ranked`); their score stays the network's P(y=1). :func:`rank` is
step 6 of the one post-processing pipeline (:mod:`regnet.pipeline.postprocess`), after
the view rule and before NMS; how the rule was chosen and what it buys:
docs/experiments.md.

Frames: ``T_points_camera`` is the camera's pose in the frame of the points and
grasps (the generator's ``camera_pose`` for its views; the identity for a cloud
in the camera's own frame, as ``regnet.infer`` reads depth images). The camera
looks along its +z axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from .. import ops
from ..geometry.grasp_set import GraspSet
from ..geometry.gripper import GripperConfig
from ..geometry.rules import antipodal_from_crop, closing_crop, estimate_normals
from ..geometry.wrench import GRAVITY, ContactPhysics

__all__ = ["MAX_CELLS", "Ranked", "SelectionConfig", "SelectionFeatures", "angular_spacing", "gravity_levers",
           "gravity_torques", "hand_samples", "hidden_fraction", "object_boxes", "rank", "selection_features",
           "view_antipodal"]

MAX_CELLS = 4_000_000
"""Most cells of :func:`hidden_fraction`'s depth buffer (16 MB)."""


@dataclass(frozen=True)
class SelectionConfig:
    """Settings of the selection checks, :func:`selection_features` and :func:`rank` (lengths in metres)."""

    max_hidden: float = 0.0
    """Largest share of the hand's samples allowed behind the observed surface (0: none)."""
    min_antipodal: float = 0.3
    """Smallest antipodal score of the grasp on the observed points (the authors' score, in [0, 1])."""
    demote: float = 0.5
    """Factor on the ranking key of a grasp that fails a check, in [0, 1)."""
    max_lever: float | None = None
    """Longest horizontal arm of gravity about the closing axis (:func:`gravity_levers`), metres; None (the
    default): no such check. On executed grasps of the training objects 3-6 cm raised the first grasp's
    success from 55% to 65% (``benchmarks.hold_study``); on the novel objects' paper protocol 5 cm changed
    nothing (57.6% / 86.4% against 57.9% / 85.8%) and made a long bottle worse, so it is off
    (docs/simulation.md)."""
    max_torque: float | None = None
    """Largest estimated gravity torque about the closing axis (:func:`gravity_torques`), in multiples of the
    fingers' torsional capacity ``2 * torsional_friction * grip_force``; None (the default): no such check.
    Executed in clutter (paper protocol, 25 rounds) 3 raised first-grasp success on the held-out tools
    (``val-tools``) from 51.5% to 67.1% but lowered it on ``val`` from 72.3% to 68.8% (a pitcher's observed
    box is mostly empty, so its rim and handle grasps are demoted), so it is off (docs/simulation.md)."""
    torque_density: float = 500.0
    """The density the torque check gives an object's observed box (its points' principal rectangle in the
    table plane times its height), kg/m^3: the simulation's density for objects of unknown mass."""
    torsional_friction: float = ContactPhysics.torsional_friction
    """Torsional friction of a finger pad, metres (the simulation's)."""
    antipodal_weight: float = 0.5
    """Weight ``w`` of the antipodal score in view in the ranking key ``(1 - w) * score + w * view antipodal``,
    in [0, 1] (0: the network's score alone)."""
    margin: float = 0.005
    """A hand sample counts as hidden only this far behind the observed surface (depth noise)."""
    cell_factor: float = 2.0
    """The depth buffer's angular cell in multiples of the cloud's ray spacing (:func:`angular_spacing`;
    1 leaves holes between the rays of a depth image, which would count as seen)."""
    samples: int = 5
    """Samples per axis of each hand box (palm, fingers): ``samples**3`` per box."""
    normal_radius: float = 0.01
    """Neighbourhood of the normals of the observed points (the baseline's)."""
    normal_neighbours: int = 30

    def __post_init__(self) -> None:
        for name in ("max_hidden", "min_antipodal", "antipodal_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        if not (np.isfinite(self.demote) and 0.0 <= self.demote < 1.0):
            raise ValueError(f"demote must be in [0, 1), got {self.demote!r}")
        if not (np.isfinite(self.margin) and self.margin >= 0.0):
            raise ValueError(f"margin must be a finite number >= 0, got {self.margin!r}")
        if not (np.isfinite(self.cell_factor) and self.cell_factor > 0.0):
            raise ValueError(f"cell_factor must be > 0, got {self.cell_factor!r}")
        for name in ("max_lever", "max_torque"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be > 0 or None, got {v!r}")
        if not (np.isfinite(self.torque_density) and self.torque_density > 0.0
                and np.isfinite(self.torsional_friction) and self.torsional_friction > 0.0):
            raise ValueError("torque_density and torsional_friction must be > 0")
        if not (np.isfinite(self.normal_radius) and self.normal_radius > 0.0):
            raise ValueError(f"normal_radius must be > 0, got {self.normal_radius!r}")
        if int(self.samples) < 2 or int(self.normal_neighbours) < 3:
            raise ValueError("samples must be >= 2 and normal_neighbours >= 3")


def hand_samples(gripper: GripperConfig, samples: int = 5) -> np.ndarray:
    """``(P * samples**3, 3)`` points filling the hand (palm, both fingers and the body behind them), in the
    grasp frame, metres (a regular grid over each of
    :attr:`~regnet.geometry.gripper.GripperConfig.hand_parts`, faces included)."""
    out = []
    for lo, hi in gripper.boxes_array(gripper.hand_parts).astype(np.float64):
        axes = [np.linspace(lo[i], hi[i], samples) for i in range(3)]
        out.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))
    return np.concatenate(out)


def angular_spacing(points_cam: np.ndarray, sample: int = 2000, seed: int = 0) -> float:
    """The median angle between neighbouring rays of a camera-frame cloud ``(N, 3)``, radians
    (one pixel's angle, ``1 / fx``, for a cloud unprojected from a depth image)."""
    pts = points_cam[points_cam[:, 2] > 1e-6]
    return _ray_spacing(pts[:, :2] / pts[:, 2:], sample, seed)


def _ray_spacing(uv: np.ndarray, sample: int = 2000, seed: int = 0) -> float:
    """:func:`angular_spacing` of rays given as ``(x/z, y/z)`` ``(n, 2)``."""
    if len(uv) < 4:
        return 0.0
    known = np.zeros((len(uv), 3), np.float32)
    known[:, :2] = uv
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(uv), size=min(sample, len(uv)), replace=False)
    d2, _ = ops.three_nn(torch.from_numpy(known[pick])[None], torch.from_numpy(known)[None])
    # the first neighbour is the point itself; the second is its nearest other ray (duplicates: 0, skipped)
    d = np.sqrt(d2[0, :, 1].numpy().astype(np.float64))
    d = d[d > 0]
    return float(np.median(d)) if d.size else 0.0


def hidden_fraction(points: np.ndarray, grasps: GraspSet, gripper: GripperConfig, T_points_camera: np.ndarray,
                    cell: float | None = None, margin: float = 0.005, samples: int = 5,
                    cell_factor: float = 2.0) -> np.ndarray:
    """``(n,)`` share of each grasp's hand samples that lie behind the observed surface.

    The observed points are binned by ray direction (square cells of ``cell``
    radians in ``x/z``, ``y/z`` of the camera frame) into a depth buffer holding
    the nearest depth per cell. A hand sample is hidden when its cell holds a
    point more than ``margin`` nearer the camera than the sample. Cells without
    a point (nothing seen there, or the ray passed the scene) and samples
    behind the camera count as seen. The buffer spans the cloud's rays; where
    that would take more than :data:`MAX_CELLS` cells (a very wide cloud), the
    cell is enlarged to fit.

    Args:
        points: ``(N, 3)`` observed cloud, metres, the grasps' frame.
        grasps: ``n`` grasps.
        gripper: their gripper.
        T_points_camera: ``(4, 4)`` camera pose in that frame (camera looking along +z).
        cell: the buffer's angular cell, radians; None: ``cell_factor`` times the cloud's
            :func:`angular_spacing`.
        margin: metres.
        samples: grid samples per axis of each hand box.
        cell_factor: see ``cell``.
    """
    n = len(grasps)
    if n == 0 or len(points) == 0:
        return np.zeros(n)
    T_cam = torch.from_numpy(np.linalg.inv(np.asarray(T_points_camera, dtype=np.float64))).float()
    Rc, tc = T_cam[:3, :3], T_cam[:3, 3]
    pc = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32)) @ Rc.T + tc
    pc = pc[pc[:, 2] > 1e-6]
    if len(pc) == 0:
        return np.zeros(n)
    z = pc[:, 2]
    uv = pc[:, :2] / z[:, None]
    if cell is None:
        cell = cell_factor * _ray_spacing(uv.numpy())
    if not cell > 0:
        return np.zeros(n)
    lo, hi = uv.min(dim=0).values, uv.max(dim=0).values
    cell = max(float(cell), float(torch.sqrt(torch.prod(hi - lo + 1e-9) / MAX_CELLS)))
    span = (torch.floor((hi - lo) / cell).long() + 1).tolist()
    ij = torch.floor((uv - lo) / cell).long()
    ij[:, 0].clamp_(max=span[0] - 1)
    ij[:, 1].clamp_(max=span[1] - 1)
    zbuf = torch.full((span[0] * span[1],), float("inf"))
    zbuf.scatter_reduce_(0, ij[:, 0] * span[1] + ij[:, 1], z, "amin")
    hs = torch.from_numpy(hand_samples(gripper, samples)).float()
    # hand samples in the camera frame: T_cam_points @ T_points_grasp @ sample
    R = Rc @ torch.tensor(grasps.rotations, dtype=torch.float32)  # (n, 3, 3)
    t = torch.tensor(grasps.origins, dtype=torch.float32) @ Rc.T + tc
    q = (hs @ R.transpose(1, 2) + t[:, None, :]).reshape(-1, 3)
    qz = q[:, 2]
    front = qz > 1e-6
    qij = torch.floor((q[:, :2] / qz.clamp(min=1e-6)[:, None] - lo) / cell)
    inside = front & (qij[:, 0] >= 0) & (qij[:, 0] < span[0]) & (qij[:, 1] >= 0) & (qij[:, 1] < span[1])
    k = torch.where(inside, qij[:, 0] * span[1] + qij[:, 1], torch.zeros_like(qz)).long()
    hidden = inside & (qz > zbuf[k] + margin)
    return hidden.reshape(n, -1).double().mean(dim=1).numpy()


def view_antipodal(points: np.ndarray, grasps: GraspSet, gripper: GripperConfig, radius: float = 0.01,
                   k: int = 30) -> np.ndarray:
    """``(n,)`` the authors' antipodal score of each grasp on the observed points ``(N, 3)``, with
    normals estimated from them (only at the points between some grasp's fingers)."""
    if len(grasps) == 0 or len(points) == 0:
        return np.zeros(len(grasps))
    crop = closing_crop(points, grasps, gripper)
    _, idx, count = crop
    used = np.unique(idx[np.arange(idx.shape[1]) < count[:, None]]).astype(np.int64)
    normals = np.zeros((len(points), 3), np.float32)
    normals[used] = estimate_normals(points, radius, k, used)
    return antipodal_from_crop(crop, normals, grasps)


def gravity_levers(grasps: GraspSet, points: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """``(n,)`` each grasp's gravity lever, metres: the horizontal arm of its object's weight about the
    closing axis, ``|(c_m - c) . u|`` with ``c`` the closing centre and ``u`` the unit horizontal
    direction across the closing axis (``z x y``; 0 for a vertical closing axis, about which gravity has no
    torque). The object is the grasp's ``object_ids`` among the ``labels`` ``(N,)`` of the observed
    ``points`` ``(N, 3)`` (z up, the table at z = 0: the detector's world frame); its centre of mass ``c_m``
    is estimated as its points' mean in the table plane at half its height. A grasp whose object has no
    point gets 0."""
    n = len(grasps)
    out = np.zeros(n)
    if n == 0:
        return out
    ids = grasps.object_ids
    y = grasps.rotations[:, :, 1]
    u = np.stack([-y[:, 1], y[:, 0], np.zeros(n)], axis=1)  # z x y
    norm = np.linalg.norm(u, axis=1)
    for k in np.unique(ids):
        P = points[labels == k]
        if len(P) == 0:
            continue
        m = ids == k
        com = np.array([*P[:, :2].mean(axis=0), 0.5 * float(P[:, 2].max())])
        r = com - grasps.closing_centers[m]
        out[m] = np.where(norm[m] > 1e-9, np.abs(np.einsum("ij,ij->i", r, u[m])) / np.maximum(norm[m], 1e-9), 0.0)
    return out


def object_boxes(points: np.ndarray, labels: np.ndarray, ids: np.ndarray) -> dict[int, tuple[np.ndarray, float, float]]:
    """For each object id of ``ids`` with points among the observed ``points (N, 3)`` (their ``labels (N,)``;
    z up, the table at z = 0): ``(com (3,), length, volume)``: its estimated centre of mass (the points' mean
    in the table plane, half its height), the longer side of its points' principal rectangle in the table plane,
    and that rectangle times its height (its observed box), metres and m^3."""
    out = {}
    for k in np.unique(ids):
        P = points[labels == k]
        if len(P) == 0:
            continue
        h = float(P[:, 2].max())
        mean_xy = P[:, :2].mean(axis=0)
        xy = P[:, :2] - mean_xy
        _, vec = np.linalg.eigh(xy.T @ xy)
        ext = np.ptp(xy @ vec, axis=0)
        out[int(k)] = (np.array([*mean_xy, 0.5 * h]), float(ext.max()), float(ext[0] * ext[1] * h))
    return out


def gravity_torques(grasps: GraspSet, points: np.ndarray, labels: np.ndarray, gripper: GripperConfig,
                    density: float = 500.0, torsional_friction: float = ContactPhysics.torsional_friction,
                    lever: np.ndarray | None = None) -> np.ndarray:
    """``(n,)`` each grasp's estimated gravity torque about its closing axis, in multiples of the fingers'
    torsional capacity: ``density * volume * g * lever / (2 * torsional_friction * gripper.grip_force)``, with the
    object's observed box ``volume`` (:func:`object_boxes`) and the gravity ``lever`` (:func:`gravity_levers`).
    Two soft-finger contacts resist a torque about the line through them by torsional friction alone (the
    analytic hold test's model, :mod:`regnet.geometry.wrench`); above 1 the estimate says the grasp slips
    unless the object is lighter than its box suggests. A grasp whose object has no point gets 0. ``lever``:
    the grasps' :func:`gravity_levers`, where the caller has them already."""
    n = len(grasps)
    out = np.zeros(n)
    if n == 0:
        return out
    if lever is None:
        lever = gravity_levers(grasps, points, labels)
    capacity = 2.0 * torsional_friction * gripper.grip_force
    for k, (_, _, vol) in object_boxes(points, labels, grasps.object_ids).items():
        m = grasps.object_ids == k
        out[m] = density * vol * GRAVITY * lever[m] / capacity
    return out


class Ranked(NamedTuple):
    """Grasps in ranking order, best first, with their ranking keys (:func:`rank`)."""

    grasps: GraspSet
    """The grasps, best first; their ``scores`` are the network's P(y=1), unchanged."""
    rank_keys: np.ndarray
    """``(n,)`` each grasp's ranking key, descending: ``(1 - w) * score + w * view antipodal``, times
    ``demote`` where a check failed (without selection: the score itself)."""
    passed: np.ndarray | None
    """``(n,)`` bool, whether each passed both checks (None: no selection ran)."""
    hold_probabilities: np.ndarray | None = None
    """``(n,)`` each grasp's P(held) by the hold model that re-ranked them (:func:`regnet.pipeline.hold.rerank`),
    or None where none did."""


class SelectionFeatures(NamedTuple):
    """What :func:`rank` needs of each of ``n`` grasps, computed once from the capture (:func:`selection_features`)."""

    view_antipodal: np.ndarray
    """``(n,)`` the antipodal score on the observed points (:func:`view_antipodal`), in [0, 1]."""
    hidden: np.ndarray | None
    """``(n,)`` share of the hand's samples behind the observed surface (:func:`hidden_fraction`), or
    None where the camera is unknown (the seen-free check is then skipped)."""
    lever: np.ndarray | None = None
    """``(n,)`` the gravity lever (:func:`gravity_levers`), metres, or None where the objects are not known
    (the lever check is then skipped)."""
    torque: np.ndarray | None = None
    """``(n,)`` the estimated gravity torque in multiples of the fingers' torsional capacity
    (:func:`gravity_torques`), or None where the objects are not known (the torque check is then skipped)."""


def selection_features(grasps: GraspSet, points: np.ndarray, gripper: GripperConfig,
                       T_points_camera: np.ndarray | None, cfg: SelectionConfig = SelectionConfig(),
                       cell: float | None = None, normal_points: np.ndarray | None = None,
                       normal_labels: np.ndarray | None = None) -> SelectionFeatures:
    """The checks' measurements of ``grasps``, which :func:`rank` turns into the order.

    Args:
        grasps: view-valid grasps in the frame of ``points``.
        points: ``(N, 3)`` observed cloud, metres (full resolution: the depth buffer's rays).
        gripper: the gripper.
        T_points_camera: ``(4, 4)`` camera pose in that frame, or None where it is unknown (the
            seen-free check is then skipped).
        cfg: the checks' settings; only the measuring ones count here (margin, cell_factor, samples,
            normal_radius, normal_neighbours).
        cell: the depth buffer's angular cell, radians (None: ``cfg.cell_factor`` times the
            ray spacing of ``points``).
        normal_points: the cloud for the normals and antipodal score (default ``points``; a
            voxel-downsampled copy is faster on large captures).
        normal_labels: ``(len(normal_points),)`` the object id of each of those points (the capture's
            labels), matching the grasps' ``object_ids``, in a frame with z up and the table at z = 0: the
            lever and torque checks' objects (None: those checks are skipped).
    """
    npts = points if normal_points is None else normal_points
    anti = view_antipodal(npts, grasps, gripper, cfg.normal_radius, cfg.normal_neighbours)
    hidden = None
    if T_points_camera is not None:
        hidden = hidden_fraction(points, grasps, gripper, T_points_camera, cell, cfg.margin, cfg.samples,
                                 cfg.cell_factor)
    lever = torque = None
    if normal_labels is not None:
        lever = gravity_levers(grasps, npts, normal_labels)
        torque = gravity_torques(grasps, npts, normal_labels, gripper, cfg.torque_density, cfg.torsional_friction,
                                 lever)
    return SelectionFeatures(anti, hidden, lever, torque)


def rank(grasps: GraspSet, features: SelectionFeatures,
         cfg: SelectionConfig = SelectionConfig()) -> Ranked:
    """The grasps ordered by the ranking key, best first: ``(1 - w) * score + w * view antipodal``
    (``w`` = ``cfg.antipodal_weight``), times ``cfg.demote`` for those that fail a check
    (``view antipodal < cfg.min_antipodal``, ``hidden > cfg.max_hidden``, ``lever > cfg.max_lever`` or
    ``torque > cfg.max_torque``);
    ties keep the input order.

    Returns:
        :class:`Ranked` ``(grasps, rank_keys, passed)``: the grasps sorted best first (scores unchanged),
        their keys, and whether each passed both checks, in that order.
    """
    anti, hidden, lever, torque = features
    if len(anti) != len(grasps) or any(f is not None and len(f) != len(grasps) for f in (hidden, lever, torque)):
        raise ValueError(f"features of {len(anti)} grasps for {len(grasps)} grasps")
    ok = anti >= cfg.min_antipodal
    if hidden is not None:
        ok &= hidden <= cfg.max_hidden
    if lever is not None and cfg.max_lever is not None:
        ok &= lever <= cfg.max_lever
    if torque is not None and cfg.max_torque is not None:
        ok &= torque <= cfg.max_torque
    key = (1.0 - cfg.antipodal_weight) * grasps.scores + cfg.antipodal_weight * anti
    keys = np.where(ok, key, key * cfg.demote)
    order = np.argsort(-keys, kind="stable")
    return Ranked(grasps[order], keys[order], ok[order])


