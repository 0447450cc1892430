"""The analytic hold test: does a parallel-jaw grasp carry its object's weight?

:func:`hold_margins` judges grasps on surface samples with outward normals, each object's centre of mass and
mass, and the contact physics of the hand (:class:`ContactPhysics`: grip force, friction, torsional friction).
Nothing in it is fitted to executed grasps: its one output is a physical ratio. The generator's labels call it
on samples of an object's convex parts, as the simulation collides them, with its true mass
(:func:`datagen.sim.wrench.hold_margins`, validated against MuJoCo in docs/generator.md); the detector can
call it on the observed points of a capture (:func:`regnet.pipeline.hold.view_hold_margins`).

For each grasp (the grasp frame of :mod:`regnet.geometry.gripper`: x approach, y closing axis):

1. **The sweep.** The hand travels ``approach_distance`` along the approach before closing; a surface
   sample of any object inside the swept palm or finger slabs stops it early, and the swept hand must stay
   above the table (``approach collision``; a caller's static obstacles come as ``blocked``).
2. **The close.** Surface samples inside the closing area are what the fingers can touch. Each finger's
   plate, closing along y, first meets the sample farthest along its direction; its contact patch is the
   samples within ``patch_depth`` of that one (the soft contact's penetration) whose surface faces the
   finger. No sample: ``empty``; the two patches on different objects: ``two objects``; patches less than
   ``min_width`` apart: ``too thin``.
3. **The contacts.** A patch in the plate's interior pushes along the closing axis; one at the plate's
   edge (a finger tip or side on a slope) pushes along the object's surface normal, and a normal tilted
   from the closing axis by more than the friction angle squeezes the object out (``squeezed out``).
4. **The wrench.** Each finger presses with the grip force ``N``. Gravity at the centre of mass, taken
   about the midpoint of the two contacts, splits into a force across the contact line, shared by both
   contacts, a torque about the contact line (resisted only by torsional friction), and a torque about the
   other two axes (a couple of opposite tangential forces, the contacts' distance apart). Each contact is
   a soft finger with MuJoCo's elliptic cone, ``(|f_t| / mu)^2 + (tau / mu_tor)^2 <= N^2``; the force
   along the contact line is taken by the hand (its fingers are coupled).

The **margin** is how many times its weight the grasp could carry: ``1 / max`` over the two contacts of
``sqrt((|f_t| / mu)^2 + (tau / mu_tor)^2) / N``; 0 for the failures of steps 1-3. A margin above 1 holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gripper import GripperConfig

__all__ = ["ContactPhysics", "GRAVITY", "HOLD_REASONS", "HoldMargins", "WrenchConfig", "hold_margins",
           "swept_bounds", "swept_hand_hits", "swept_hand_probes"]

HOLD_REASONS = ("holds", "slips", "approach collision", "empty", "two objects", "too thin", "squeezed out")
"""Verdicts of :func:`hold_margins` (``HoldMargins.reason`` indexes this)."""

GRAVITY = 9.81

SWEEP_STRIDE = 3
"""The approach sweep is tested on every 3rd surface sample (about 4 mm apart at the default spacing)."""

FACING = 0.25
"""A patch sample faces its finger when its normal's component towards the finger exceeds this (75 degrees)."""


@dataclass(frozen=True)
class ContactPhysics:
    """The hand's contact physics the test needs (SI units); the simulation's
    :class:`~datagen.sim.physics.PhysicsConfig` takes its defaults from here."""

    friction: float = 1.0
    """Sliding friction of the finger contacts (VGN uses 1.0)."""
    torsional_friction: float = 0.005
    """Torsional friction, metres (MuJoCo's condim 4)."""
    grip_force: float = 20.0
    """Force of each finger, newtons (VGN / GIGA: 20 N)."""
    approach_distance: float = 0.05
    """The hand travels this far along the approach before closing, metres (VGN: 5 cm)."""
    min_width: float = 0.001
    """Fingers closer than this at the end have closed on nothing, metres."""


@dataclass(frozen=True)
class WrenchConfig:
    """Settings of the analytic test that are not physics (metres)."""

    patch_depth: float = 0.002
    """Samples within this of a finger's first contact form its patch (the soft contacts press 1-3 mm in
    at 20 N: PhysicsConfig.contact_solref)."""
    edge_margin: float = 0.0015
    """A patch centre nearer than this to the plate's edge (finger tip, base or side) is an edge contact."""
    spacing: float = 0.0025
    """Mean distance between surface samples (1.5 mm agreed with the executed grasps as well, at 2.5 times the
    time: ROC AUC 0.868 against 0.870 on 2,594 grasps of the YCB training objects)."""
    max_samples: int = 60000
    """Surface samples per object at most."""



@dataclass
class HoldMargins:
    """The verdict of each grasp (arrays of length G)."""

    margin: np.ndarray
    """How many times the object's weight the grasp could carry; 0 where ``reason`` is a failure of the
    sweep, the close or the contacts."""
    reason: np.ndarray
    """Index into :data:`HOLD_REASONS`."""
    target: np.ndarray
    """The object the fingers close on, 1..K (0: none)."""
    lever: np.ndarray
    """Distance of the centre of mass from the contact line, metres (NaN without contacts)."""
    width: np.ndarray
    """Distance between the two contact patches along the closing axis, metres (NaN without contacts)."""

    def reasons(self) -> list[str]:
        return [HOLD_REASONS[int(r)] for r in self.reason]


def swept_hand_probes(gripper: GripperConfig, reach: float, step: float = 0.004) -> np.ndarray:
    """``(M, 3)`` points on the faces of the hand swept ``reach`` back along the approach (the palm box and the
    two finger slabs, each grown backwards by ``reach``), grasp frame, about ``step`` apart."""
    g = gripper
    outer = 0.5 * g.width + g.finger_thickness
    boxes = [(-g.palm_depth - reach, 0.0, -outer, outer)]
    boxes += [(-reach, g.depth, lo, hi) for lo, hi in ((0.5 * g.width, outer), (-outer, -0.5 * g.width))]
    out = []
    for x0, x1, y0, y1 in boxes:
        xs = np.linspace(x0, x1, max(2, int(np.ceil((x1 - x0) / step)) + 1))
        ys = np.linspace(y0, y1, max(2, int(np.ceil((y1 - y0) / step)) + 1))
        zs = np.linspace(-0.5 * g.height, 0.5 * g.height, max(2, int(np.ceil(g.height / step)) + 1))
        X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
        face = (np.isin(X, xs[[0, -1]]) | np.isin(Y, ys[[0, -1]]) | np.isin(Z, zs[[0, -1]]))
        out.append(np.column_stack([X[face], Y[face], Z[face]]))
    return np.concatenate(out)


def swept_bounds(grasp_poses: np.ndarray, gripper: GripperConfig, reach: float) -> tuple[np.ndarray, float]:
    """Centres ``(G, 3)`` and radius of spheres that hold each grasp's hand swept ``reach`` back along its
    approach (:func:`swept_hand_probes`), world frame, metres."""
    g = gripper
    T = np.asarray(grasp_poses, np.float64).reshape(-1, 4, 4)
    outer = 0.5 * g.width + g.finger_thickness
    x = 0.5 * (g.depth - g.palm_depth - reach)
    r = float(np.linalg.norm([0.5 * (g.depth + g.palm_depth + reach), outer, 0.5 * g.height])) + 1e-6
    return T[:, :3, 3] + T[:, :3, 0] * x, r


def swept_hand_hits(grasp_poses: np.ndarray, candidates: np.ndarray, gripper: GripperConfig, reach: float,
                    inside) -> np.ndarray:
    """``(G,)`` True for the grasps among ``candidates`` (indices) whose swept hand (:func:`swept_hand_probes`)
    has a probe where ``inside(points (n, 3)) -> (n,) bool`` says so (the table, an obstacle)."""
    T = np.asarray(grasp_poses, np.float64).reshape(-1, 4, 4)
    out = np.zeros(len(T), bool)
    idx = np.asarray(candidates, np.int64)
    if not len(idx):
        return out
    probes = swept_hand_probes(gripper, reach)
    for i0 in np.array_split(idx, max(1, int(np.ceil(len(idx) / 256)))):
        W = np.einsum("gij,pj->gpi", T[i0, :3, :3], probes) + T[i0, None, :3, 3]
        out[i0[np.asarray(inside(W.reshape(-1, 3)), bool).reshape(W.shape[:2]).any(1)]] = True
    return out


def _ragged(lists) -> tuple[np.ndarray, np.ndarray]:
    """A KD-tree's per-query index lists as ``(index, query)`` arrays, grouped by query in order."""
    counts = np.fromiter((len(x) for x in lists), np.int64, len(lists))
    idx = np.concatenate([np.asarray(x, np.int64) for x in lists]) if counts.sum() else np.zeros(0, np.int64)
    return idx, np.repeat(np.arange(len(lists)), counts)


def _to_grasp(points: np.ndarray, gid: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Each row of ``points (n, 3)`` in the frame ``(R[gid], t[gid])`` of its grasp; the rows grouped by
    ``gid`` in increasing order (as :func:`_ragged` gives them): one small product per grasp."""
    out = np.empty_like(points)
    bounds = np.searchsorted(gid, np.arange(len(R) + 1))
    for k in np.flatnonzero(np.diff(bounds)):
        a, b = bounds[k], bounds[k + 1]
        out[a:b] = (points[a:b] - t[k]) @ R[k]
    return out


def _sum_by(group: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """``(n, d)`` sums of the rows of ``values (m, d)`` by ``group (m,)``."""
    return np.stack([np.bincount(group, values[:, k], n) for k in range(values.shape[1])], axis=1)


def hold_margins(points: np.ndarray, normals: np.ndarray, object_of: np.ndarray, com: np.ndarray, mass: np.ndarray,
                 grasp_poses: np.ndarray, gripper: GripperConfig, physics: ContactPhysics,
                 cfg: WrenchConfig = WrenchConfig(), table_z: float | None = 0.0,
                 blocked: np.ndarray | None = None) -> HoldMargins:
    """The analytic hold test (module docstring) of ``grasp_poses (G, 4, 4)`` (T_world_grasp, finger-base
    origins) on surface samples ``points (S, 3)`` with outward unit ``normals (S, 3)`` of the objects
    ``object_of (S,)`` (1..K) whose centres of mass are ``com (K, 3)`` and masses ``mass (K,)`` (kg), all in the
    world frame, metres, above the table top ``table_z`` (None: no table), which the swept hand must not
    enter; ``blocked (G,)``: grasps whose swept hand the caller found in a static obstacle. Every grasp at once
    (ragged neighbourhoods flattened, reductions by grasp)."""
    from scipy.spatial import cKDTree

    G = len(grasp_poses)
    margin = np.zeros(G)
    reason = np.full(G, HOLD_REASONS.index("empty"), np.int64)
    target = np.zeros(G, np.int64)
    lever = np.full(G, np.nan)
    width = np.full(G, np.nan)
    P, N, O = (np.asarray(points, np.float64).reshape(-1, 3), np.asarray(normals, np.float64).reshape(-1, 3),
               np.asarray(object_of, np.int64).ravel())
    com, mass = np.asarray(com, np.float64).reshape(-1, 3), np.asarray(mass, np.float64).ravel()
    if G == 0 or not len(mass) or not len(P):
        return HoldMargins(margin, reason, target, lever, width)
    R_all = np.asarray(grasp_poses, np.float64)[:, :3, :3]
    t_all = np.asarray(grasp_poses, np.float64)[:, :3, 3]
    failed = np.zeros(G, bool)

    def fail(mask: np.ndarray, why: str) -> None:
        new = mask & ~failed
        reason[new] = HOLD_REASONS.index(why)
        failed[new] = True

    g = gripper
    reach = physics.approach_distance
    outer = 0.5 * g.width + g.finger_thickness
    mu, mu_t, F = physics.friction, physics.torsional_friction, physics.grip_force

    # 1. the sweep: the static scene (the swept hand below the table; ``blocked``: the caller's obstacles),
    # then every SWEEP_STRIDE-th object sample (a surface about 4 mm apart at 2.5 mm spacing)
    if blocked is not None:
        fail(np.asarray(blocked, bool), "approach collision")
    sweep_c, sweep_r = swept_bounds(grasp_poses, g, reach)
    if table_z is not None:
        low = np.flatnonzero(sweep_c[:, 2] - sweep_r < table_z - 0.001)
        fail(swept_hand_hits(grasp_poses, low, g, reach, lambda W: W[:, 2] < table_z - 0.001), "approach collision")
    sweep = np.arange(0, len(P), SWEEP_STRIDE)
    js, jg = _ragged(cKDTree(P[sweep]).query_ball_point(sweep_c, sweep_r))
    if len(js):
        x, y, z = _to_grasp(P[sweep[js]], jg, R_all, t_all).T
        ay = np.abs(y)
        in_z = np.abs(z) < 0.5 * g.height
        palm = in_z & (x > -g.palm_depth - reach) & (x < 0.0) & (ay < outer)
        fingers = in_z & (x > -reach) & (x < g.depth) & (ay >= 0.5 * g.width) & (ay < outer)
        fail(np.bincount(jg[palm | fingers], minlength=G) > 0, "approach collision")
    # 2. the close: the samples inside the closing area, each finger's first contact and its patch
    close_r = float(np.linalg.norm([0.5 * g.depth, 0.5 * g.width, 0.5 * g.height])) + 1e-6
    idx, gid = _ragged(cKDTree(P).query_ball_point(t_all + R_all[:, :, 0] * (0.5 * g.depth), close_r))
    keep = ~failed[gid]
    idx, gid = idx[keep], gid[keep]
    q = _to_grasp(P[idx], gid, R_all, t_all)
    inside = (np.abs(q[:, 2]) < 0.5 * g.height) & (q[:, 0] >= 0.0) & (q[:, 0] <= g.depth) & (np.abs(q[:, 1]) < 0.5 * g.width)
    idx, gid, q = idx[inside], gid[inside], q[inside]
    n_in = np.bincount(gid, minlength=G)
    fail(n_in == 0, "empty")
    if not len(gid):
        return HoldMargins(margin, reason, target, lever, width)
    ni = _to_grasp(N[idx], gid, R_all, np.zeros_like(t_all))
    oi = O[idx]
    yl = np.full(G, -np.inf)
    yr = np.full(G, np.inf)
    np.maximum.at(yl, gid, q[:, 1])
    np.minimum.at(yr, gid, q[:, 1])
    patches = []
    for side, first, face in ((1.0, yl, ni[:, 1] > FACING), (-1.0, yr, ni[:, 1] < -FACING)):
        near_first = side * (q[:, 1] - first[gid]) >= -cfg.patch_depth
        faced = near_first & face
        # a patch is the surface that faces its finger (not the sides of an edge it presses on), where any does
        use_faced = np.bincount(gid[faced], minlength=G) > 0
        sel = np.where(use_faced[gid], faced, near_first)
        cnt = np.bincount(gid[sel], minlength=G)
        votes = np.zeros((G, len(mass) + 1))
        np.add.at(votes, (gid[sel], oi[sel]), 1.0)
        centre = _sum_by(gid[sel], q[sel], G) / np.maximum(cnt, 1)[:, None]
        normal = _sum_by(gid[sel], ni[sel], G)
        patches.append((centre, normal, votes.argmax(1)))
    (cl, nl, ol), (cr, nr, orr) = patches
    live = ~failed
    target[live] = ol[live]
    fail(ol != orr, "two objects")
    fail(yl - yr < physics.min_width, "too thin")
    # 3. edge contacts squeezed out: a patch at the plate's tip, base or side edge whose normal is tilted from
    # the closing axis beyond the friction angle
    cos_max = np.cos(np.arctan(mu))
    for c, n, push in ((cl, nl, -1.0), (cr, nr, 1.0)):
        edge = (c[:, 0] < cfg.edge_margin) | (c[:, 0] > g.depth - cfg.edge_margin) | (np.abs(c[:, 2]) > 0.5 * g.height - cfg.edge_margin)
        cos = -push * n[:, 1] / np.maximum(np.linalg.norm(n, axis=1), 1e-12)
        fail(edge & (cos < cos_max), "squeezed out")
    # 4. the wrench of the weight on the two soft-finger contacts
    ok = np.flatnonzero(~failed)
    if len(ok):
        R, t = R_all[ok], t_all[ok]
        k = ol[ok] - 1
        u = cl[ok] - cr[ok]
        d = np.linalg.norm(u, axis=1)
        u = u / d[:, None]
        mid = 0.5 * (cl[ok] + cr[ok])
        w = (mass[k] * GRAVITY)[:, None] * -R[:, 2, :]  # the weight (0, 0, -m g) in each grasp frame
        r = np.einsum("nij,ni->nj", R, com[k] - t) - mid
        tau = np.cross(r, w)
        w_t = w - np.sum(w * u, axis=1, keepdims=True) * u
        tau_u = np.sum(tau * u, axis=1)
        tau_p = tau - tau_u[:, None] * u
        couple = -np.cross(tau_p, u) / d[:, None]
        torsion = 0.5 * np.abs(tau_u) / mu_t
        use = np.maximum(np.hypot(np.linalg.norm(-0.5 * w_t + couple, axis=1) / mu, torsion),
                         np.hypot(np.linalg.norm(-0.5 * w_t - couple, axis=1) / mu, torsion)) / F
        margin[ok] = 1.0 / np.maximum(use, 1e-9)
        reason[ok] = np.where(margin[ok] > 1.0, HOLD_REASONS.index("holds"), HOLD_REASONS.index("slips"))
        lever[ok] = np.linalg.norm(r - np.sum(r * u, axis=1, keepdims=True) * u, axis=1)
        width[ok] = d
    return HoldMargins(margin, reason, target, lever, width)
