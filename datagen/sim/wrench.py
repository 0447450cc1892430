"""The analytic hold test: does a parallel-jaw grasp carry its object's weight?

A fast physical verdict for every labelled grasp, from the same things that decide the simulation's
outcome (:mod:`datagen.sim.world`): the object's convex parts, mass and centre of mass
(:func:`~datagen.sim.physics.object_physics`), the hand of the one :class:`~regnet.geometry.GripperConfig`,
and :class:`~datagen.sim.physics.PhysicsConfig`'s grip force, friction and torsional friction. Nothing in
it is fitted to executed grasps: its one output is a physical ratio, and ``python -m datagen.hold_labels``
validates it against MuJoCo on objects it was not written for (docs/generator.md, "Physical labels").

For each grasp (the grasp frame of :mod:`regnet.geometry.gripper`: x approach, y closing axis):

1. **The sweep.** The hand travels ``approach_distance`` along the approach before closing; a surface
   point of any object inside the swept palm or finger slabs stops it early, and the swept hand must stay out
   of the bin walls and distractors and above the table (``approach collision``).
2. **The close.** Surface samples of every object (its convex parts, as the simulation collides them)
   inside the closing area are what the fingers can touch. Each finger's plate, closing along y, first meets
   the sample farthest along its direction; its contact patch is the samples within ``patch_depth`` of that
   one (the soft contact's penetration) whose surface faces the finger. No sample: ``empty``; the two patches on different objects:
   ``two objects``; patches less than ``PhysicsConfig.min_width`` apart: ``too thin``.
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

from regnet.geometry import GripperConfig

from .physics import ObjectPhysics, PhysicsConfig

__all__ = ["HOLD_REASONS", "HoldMargins", "WrenchConfig", "hold_margins", "object_surface", "swept_hand_probes"]

HOLD_REASONS = ("holds", "slips", "approach collision", "empty", "two objects", "too thin", "squeezed out")
"""Verdicts of :func:`hold_margins` (``HoldMargins.reason`` indexes this)."""

GRAVITY = 9.81

SWEEP_STRIDE = 3
"""The approach sweep is tested on every 3rd surface sample (about 4 mm apart at the default spacing)."""

FACING = 0.25
"""A patch sample faces its finger when its normal's component towards the finger exceeds this (75 degrees)."""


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


def object_surface(physics: ObjectPhysics, spacing: float, max_samples: int, seed: int = 0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-uniform samples of the surfaces of ``physics``'s convex parts (the shape the simulation
    collides), with their outward normals, and the centre of mass (mass spread over the parts in proportion
    to their volumes, as the simulation does), all in the object's frame: ``(S, 3), (S, 3), (3,)``."""
    tris, cents, vols = [], [], []
    for (v, f), vol in zip(physics.parts, physics.volumes):
        t = v[f]  # (F, 3, 3)
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        c = v.mean(0)
        flip = np.einsum("ij,ij->i", n, t.mean(1) - c) < 0  # orient outwards (a part is convex)
        t[flip] = t[flip][:, ::-1]
        tris.append(t)
        # the part's centroid: the volume-weighted centroids of the tetrahedra (c, triangle)
        tv = np.einsum("ij,ij->i", np.cross(t[:, 1] - c, t[:, 2] - c), t[:, 0] - c) / 6.0
        cents.append(((t.sum(1) + c) / 4.0 * tv[:, None]).sum(0) / max(tv.sum(), 1e-18))
        vols.append(vol)
    T = np.concatenate(tris)
    cr = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    keep = area > 0
    T, cr, area = T[keep], cr[keep], area[keep]
    n = int(np.clip(area.sum() / spacing**2, 500, max_samples))
    rng = np.random.default_rng(seed)
    k = rng.choice(len(T), size=n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    s = np.sqrt(u)
    a, b = 1.0 - s, s * (1.0 - w)
    pts = a[:, None] * T[k, 0] + b[:, None] * T[k, 1] + (1.0 - a - b)[:, None] * T[k, 2]
    nrm = cr[k] / np.linalg.norm(cr[k], axis=1, keepdims=True)
    vols = np.asarray(vols)
    com = (np.asarray(cents) * vols[:, None]).sum(0) / vols.sum()
    return pts, nrm, com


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


def hold_margins(objects: list[ObjectPhysics], poses: np.ndarray, grasp_poses: np.ndarray, gripper: GripperConfig,
                 physics: PhysicsConfig, cfg: WrenchConfig = WrenchConfig(), surfaces: dict | None = None,
                 obstacles=None, table_z: float | None = 0.0) -> HoldMargins:
    """The analytic hold test (module docstring) of ``grasp_poses (G, 4, 4)`` (T_world_grasp, finger-base
    origins) on the objects at ``poses (K, 4, 4)`` (T_world_object), among the static ``obstacles``
    (:class:`~datagen.layout.Obstacles`: bin walls, distractors) above the table top ``table_z`` (None: no
    table), which the swept hand must not enter either. ``surfaces`` memoises :func:`object_surface` by
    object name. Every grasp at once (ragged neighbourhoods flattened, reductions by grasp)."""
    from scipy.spatial import cKDTree

    G = len(grasp_poses)
    margin = np.zeros(G)
    reason = np.full(G, HOLD_REASONS.index("empty"), np.int64)
    target = np.zeros(G, np.int64)
    lever = np.full(G, np.nan)
    width = np.full(G, np.nan)
    if G == 0 or not len(objects):
        return HoldMargins(margin, reason, target, lever, width)
    surfaces = {} if surfaces is None else surfaces
    P, N, O, com, mass = [], [], [], [], []
    for k, (ob, T) in enumerate(zip(objects, np.asarray(poses, np.float64).reshape(-1, 4, 4))):
        if ob.name not in surfaces:
            surfaces[ob.name] = object_surface(ob, cfg.spacing, cfg.max_samples)
        p, n, c = surfaces[ob.name]
        P.append(p @ T[:3, :3].T + T[:3, 3])
        N.append(n @ T[:3, :3].T)
        O.append(np.full(len(p), k + 1))
        com.append(T[:3, :3] @ c + T[:3, 3])
        mass.append(ob.mass)
    P, N, O = np.concatenate(P), np.concatenate(N), np.concatenate(O)
    com, mass = np.asarray(com), np.asarray(mass)
    g = gripper
    reach = physics.approach_distance
    outer = 0.5 * g.width + g.finger_thickness
    mu, mu_t, F = physics.friction, physics.torsional_friction, physics.grip_force
    R_all = np.asarray(grasp_poses, np.float64)[:, :3, :3]
    t_all = np.asarray(grasp_poses, np.float64)[:, :3, 3]
    failed = np.zeros(G, bool)

    def fail(mask: np.ndarray, why: str) -> None:
        new = mask & ~failed
        reason[new] = HOLD_REASONS.index(why)
        failed[new] = True

    # 1. the sweep: the static scene (probes of the swept hand inside an obstacle or below the table), then
    # every SWEEP_STRIDE-th object sample (the samples are in random order: a surface about 4 mm apart)
    probes = swept_hand_probes(g, reach)
    sweep_x = 0.5 * (g.depth - g.palm_depth - reach)
    sweep_r = float(np.linalg.norm([0.5 * (g.depth + g.palm_depth + reach), outer, 0.5 * g.height])) + 1e-6
    sweep_c = t_all + R_all[:, :, 0] * sweep_x
    candidates = np.ones(G, bool) if table_z is None else np.zeros(G, bool)
    if table_z is not None:
        candidates |= sweep_c[:, 2] - sweep_r < table_z - 0.001
    if obstacles is not None and len(obstacles):
        for kind, size, T in zip(obstacles.kind, obstacles.size, obstacles.pose):
            local = np.abs((sweep_c - T[:3, 3]) @ T[:3, :3])
            half = 0.5 * size if kind == 0 else np.array([size[0], size[0], 0.5 * size[2]])
            candidates |= np.linalg.norm(np.maximum(local - half, 0.0), axis=1) < sweep_r
    near_static = np.flatnonzero(candidates)
    for i0 in np.array_split(near_static, max(1, int(np.ceil(len(near_static) / 256)))):
        if not len(i0):
            continue
        W = np.einsum("gij,pj->gpi", R_all[i0], probes) + t_all[i0, None]
        hit = np.zeros(W.shape[:2], bool)
        if table_z is not None:
            hit |= W[..., 2] < table_z - 0.001
        if obstacles is not None and len(obstacles):
            hit |= obstacles.contains(W.reshape(-1, 3)).reshape(W.shape[:2])
        blocked = np.zeros(G, bool)
        blocked[i0[hit.any(1)]] = True
        fail(blocked, "approach collision")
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
        votes = np.zeros((G, len(objects) + 1))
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
