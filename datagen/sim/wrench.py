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

SWEEP_STRIDE = 7
"""The approach sweep is tested on every 7th surface sample (about 4 mm apart at the default spacing)."""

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
    spacing: float = 0.0015
    """Mean distance between surface samples."""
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


def hold_margins(objects: list[ObjectPhysics], poses: np.ndarray, grasp_poses: np.ndarray, gripper: GripperConfig,
                 physics: PhysicsConfig, cfg: WrenchConfig = WrenchConfig(), surfaces: dict | None = None,
                 obstacles=None, table_z: float | None = 0.0) -> HoldMargins:
    """The analytic hold test (module docstring) of ``grasp_poses (G, 4, 4)`` (T_world_grasp, finger-base
    origins) on the objects at ``poses (K, 4, 4)`` (T_world_object), among the static ``obstacles``
    (:class:`~datagen.layout.Obstacles`: bin walls, distractors) above the table top ``table_z`` (None: no
    table), which the swept hand must not enter either. ``surfaces`` memoises :func:`object_surface` by
    object name."""
    from scipy.spatial import cKDTree

    G = len(grasp_poses)
    margin = np.zeros(G)
    reason = np.zeros(G, np.int64)
    target = np.zeros(G, np.int64)
    lever = np.full(G, np.nan)
    width = np.full(G, np.nan)
    if G == 0 or not len(objects):
        reason[:] = HOLD_REASONS.index("empty")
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
    tilt_max = np.arctan(mu)
    R_all = np.asarray(grasp_poses, np.float64)[:, :3, :3]
    t_all = np.asarray(grasp_poses, np.float64)[:, :3, 3]
    # the sweep is tested on every SWEEP_STRIDE-th sample (the samples are in random order: a sparser
    # surface, about 4 mm apart), within the ball around the swept hand's centre that holds it
    sweep = np.arange(0, len(P), SWEEP_STRIDE)
    sweep_x = 0.5 * (g.depth - g.palm_depth - reach)
    sweep_r = float(np.linalg.norm([0.5 * (g.depth + g.palm_depth + reach), outer, 0.5 * g.height])) + 1e-6
    near_sweep = cKDTree(P[sweep]).query_ball_point(t_all + R_all[:, :, 0] * sweep_x, sweep_r)
    # the closing area, within the ball around its centre
    close_r = float(np.linalg.norm([0.5 * g.depth, 0.5 * g.width, 0.5 * g.height])) + 1e-6
    near = cKDTree(P).query_ball_point(t_all + R_all[:, :, 0] * (0.5 * g.depth), close_r)
    down = np.array([0.0, 0.0, -1.0])
    # the static scene: probes of the swept hand inside an obstacle or more than a millimetre below the table
    probes = swept_hand_probes(g, reach)
    blocked = np.zeros(G, bool)
    for i0 in range(0, G, 256):
        W = np.einsum("gij,pj->gpi", R_all[i0:i0 + 256], probes) + t_all[i0:i0 + 256, None]
        hit = np.zeros(W.shape[:2], bool)
        if table_z is not None:
            hit |= W[..., 2] < table_z - 0.001
        if obstacles is not None and len(obstacles):
            hit |= obstacles.contains(W.reshape(-1, 3)).reshape(W.shape[:2])
        blocked[i0:i0 + 256] = hit.any(1)
    for i in range(G):
        R, t = R_all[i], t_all[i]
        if blocked[i]:
            reason[i] = HOLD_REASONS.index("approach collision")
            continue
        js = sweep[np.asarray(near_sweep[i], np.int64)]
        if len(js):
            x, y, z = ((P[js] - t) @ R).T
            in_z = np.abs(z) < 0.5 * g.height
            palm = in_z & (x > -g.palm_depth - reach) & (x < 0.0) & (np.abs(y) < outer)
            fingers = in_z & (x > -reach) & (x < g.depth) & (np.abs(y) >= 0.5 * g.width) & (np.abs(y) < outer)
            if (palm | fingers).any():
                reason[i] = HOLD_REASONS.index("approach collision")
                continue
        idx = np.asarray(near[i], np.int64)
        q = (P[idx] - t) @ R  # grasp frame
        inside = (np.abs(q[:, 2]) < 0.5 * g.height) & (q[:, 0] >= 0.0) & (q[:, 0] <= g.depth) & (np.abs(q[:, 1]) < 0.5 * g.width)
        if not inside.any():
            reason[i] = HOLD_REASONS.index("empty")
            continue
        qi, oi, ni = q[inside], O[idx[inside]], N[idx[inside]] @ R
        yl, yr = qi[:, 1].max(), qi[:, 1].min()
        pl, pr = qi[:, 1] >= yl - cfg.patch_depth, qi[:, 1] <= yr + cfg.patch_depth
        # a patch is the surface that faces its finger (not the sides of an edge it presses on)
        fl, fr = pl & (ni[:, 1] > FACING), pr & (ni[:, 1] < -FACING)
        pl, pr = (fl if fl.any() else pl), (fr if fr.any() else pr)
        ol, orr = np.bincount(oi[pl]).argmax(), np.bincount(oi[pr]).argmax()
        target[i] = ol
        if ol != orr:
            reason[i] = HOLD_REASONS.index("two objects")
            continue
        if yl - yr < physics.min_width:
            reason[i] = HOLD_REASONS.index("too thin")
            continue
        cl, cr = qi[pl].mean(0), qi[pr].mean(0)
        squeezed = False
        for c, sel, push in ((cl, pl, -1.0), (cr, pr, 1.0)):
            edge = (c[0] < cfg.edge_margin or c[0] > g.depth - cfg.edge_margin
                    or abs(c[2]) > 0.5 * g.height - cfg.edge_margin)
            if edge:  # a finger's tip, base or side edge on a slope (along the approach or across the finger)
                n = ni[sel].mean(0)
                n = n / max(np.linalg.norm(n), 1e-12)
                # the finger pushes along ``push * y``; the object's outward normal there should face it
                if np.arccos(np.clip(-push * n[1], -1.0, 1.0)) > tilt_max:
                    squeezed = True
        if squeezed:
            reason[i] = HOLD_REASONS.index("squeezed out")
            continue
        k = ol - 1
        u = cl - cr
        d = float(np.linalg.norm(u))
        u = u / d
        mid = 0.5 * (cl + cr)
        w = mass[k] * GRAVITY * (R.T @ down)
        r = (com[k] - t) @ R - mid
        tau = np.cross(r, w)
        w_t = w - (w @ u) * u
        tau_u = tau @ u
        tau_p = tau - tau_u * u
        couple = -np.cross(tau_p, u) / d
        t_l, t_r = -0.5 * w_t + couple, -0.5 * w_t - couple
        use = max(np.hypot(np.linalg.norm(t_l) / mu, 0.5 * tau_u / mu_t),
                  np.hypot(np.linalg.norm(t_r) / mu, 0.5 * tau_u / mu_t)) / F
        margin[i] = 1.0 / max(use, 1e-9)
        reason[i] = HOLD_REASONS.index("holds" if margin[i] > 1.0 else "slips")
        lever[i] = float(np.linalg.norm(r - (r @ u) * u))
        width[i] = d
    return HoldMargins(margin, reason, target, lever, width)
