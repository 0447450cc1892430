"""Procedural tools: long, heavy and flat objects whose weight hangs far from most grasps.

Issue #32's failures on novel objects are the heavy, long ones (a power drill, a spray bottle) and the thin,
flat ones; the training sets had neither (the random shapes are at most 16 cm long and as dense as wood, the
hollow shapes are vessels). Each tool here is a union of convex solids, each a kind of its own
(``index % 5`` through :data:`TOOL_KINDS`):

* **hammer**: a round handle with a box head across its end;
* **drill**: a pistol shape: a round barrel, a grip below it, a battery block under the grip, a chuck in front;
* **spatula**: a round handle and a thin flat blade (2-6 mm) at its end;
* **wrench**: a flat bar with a wider jaw block at one or both ends;
* **sprayer**: a tapered bottle body (a frustum of rectangles), a neck, a trigger head reaching forward.

The solids are the exact convex decomposition the grasp-execution simulation (``datagen/sim``) collides,
and the mesh is their closed surfaces concatenated (adjacent solids overlap by 1 mm, as the hollow shapes'
handle arms sit in their walls). Each tool has its own density, 300-1,300 kg/m^3 (a plastic handle to a
metal head; the mass is the density times the solids' volume, clipped by ``PhysicsConfig.mass_range``), so
that the same shape is light in one scene set and heavy in another and only its size says how heavy it may be.

Shapes are seeded by index as the other procedural sets: the ``index``-th tool comes from its own
``np.random.default_rng([TOOL_SEED, index])``, the same on every machine.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TOOL_DENSITY", "TOOL_KINDS", "TOOL_SEED", "tool_parts", "tool_shape"]

#: Seed constant of the tools' generators.
TOOL_SEED = 20261224

#: Kinds, in the order ``index % 5`` picks them.
TOOL_KINDS = ("hammer", "drill", "spatula", "wrench", "sprayer")

#: The range each tool's density is drawn from, kg/m^3.
TOOL_DENSITY = (300.0, 1300.0)

#: Overlap of adjacent solids, metres (each solid's end is buried this far in its neighbour).
OVERLAP = 0.001

#: Sides of the polygons of round solids.
ROUND_SIDES = 24


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def tool_shape(index: int) -> tuple[str, dict[str, float]]:
    """The ``index``-th tool: ``(kind, parameters)``, lengths in metres, ``density`` in kg/m^3.

    Sizes: hammer handle radius 1.1-1.8 cm and length 18-28 cm, head 8-12 cm across, 2.2-3.5 cm square; drill
    barrel radius 2.5-3.5 cm and length 14-20 cm, grip 3-4 x 3.5-4.5 x 8-12 cm, battery 7-9 x 5.5-7 x 3-4.5 cm;
    spatula handle radius 0.8-1.4 cm and length 12-20 cm, blade 6-11 x 5-9 cm, 2-6 mm thick; wrench bar
    14-24 x 1.5-3 cm, 5-12 mm thick, jaws 2.5-4 x 3.5-5 cm; sprayer body 7-10 x 4-6 cm at the bottom, 14-20 cm
    tall, its top 75-95 % of the bottom, neck radius 1.2-1.6 cm, head 6-9 cm long reaching 2-4 cm forward.
    """
    if index < 0:
        raise ValueError(f"tool index must be >= 0, got {index}")
    rng = np.random.default_rng([TOOL_SEED, index])
    kind = TOOL_KINDS[index % len(TOOL_KINDS)]
    if kind == "hammer":
        p = dict(r=_u(rng, 0.011, 0.018), length=_u(rng, 0.18, 0.28), head=_u(rng, 0.08, 0.12),
                 head_side=_u(rng, 0.022, 0.035))
    elif kind == "drill":
        p = dict(r=_u(rng, 0.025, 0.035), length=_u(rng, 0.14, 0.20), grip_x=_u(rng, 0.03, 0.04),
                 grip_y=_u(rng, 0.035, 0.045), grip_z=_u(rng, 0.08, 0.12), grip_at=_u(rng, 0.2, 0.45),
                 bat_x=_u(rng, 0.07, 0.09), bat_y=_u(rng, 0.055, 0.07), bat_z=_u(rng, 0.03, 0.045),
                 chuck_r=_u(rng, 0.012, 0.018), chuck_len=_u(rng, 0.02, 0.04))
    elif kind == "spatula":
        p = dict(r=_u(rng, 0.008, 0.014), length=_u(rng, 0.12, 0.20), blade_x=_u(rng, 0.06, 0.11),
                 blade_y=_u(rng, 0.05, 0.09), blade_z=_u(rng, 0.002, 0.006))
    elif kind == "wrench":
        p = dict(length=_u(rng, 0.14, 0.24), bar_y=_u(rng, 0.015, 0.03), bar_z=_u(rng, 0.005, 0.012),
                 jaw_x=_u(rng, 0.025, 0.04), jaw_y=_u(rng, 0.035, 0.05), both=float(rng.random() < 0.5))
    else:
        p = dict(body_x=_u(rng, 0.07, 0.10), body_y=_u(rng, 0.04, 0.06), height=_u(rng, 0.14, 0.20),
                 taper=_u(rng, 0.75, 0.95), neck_r=_u(rng, 0.012, 0.016), neck_h=_u(rng, 0.02, 0.03),
                 head_x=_u(rng, 0.06, 0.09), head_y=_u(rng, 0.03, 0.04), head_z=_u(rng, 0.04, 0.06),
                 reach=_u(rng, 0.02, 0.04))
    p["density"] = _u(rng, *TOOL_DENSITY)
    return kind, p


def _box(lo, hi) -> np.ndarray:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def _rod(axis: int, start: float, stop: float, r: float, centre=(0.0, 0.0)) -> np.ndarray:
    """A round rod (a ``ROUND_SIDES``-gon prism) along world axis ``axis`` from ``start`` to ``stop``."""
    a = 2 * np.pi * np.arange(ROUND_SIDES) / ROUND_SIDES
    ring = np.stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)], 1)
    other = [i for i in range(3) if i != axis]
    pts = np.zeros((2 * ROUND_SIDES, 3))
    for k, s in enumerate((start, stop)):
        sl = slice(k * ROUND_SIDES, (k + 1) * ROUND_SIDES)
        pts[sl, axis], pts[sl, other[0]], pts[sl, other[1]] = s, ring[:, 0], ring[:, 1]
    return pts


def tool_parts(kind: str, p: dict[str, float]) -> list[np.ndarray]:
    """The convex solids of a tool, each a ``(P_i, 3)`` point set whose hull is the solid (metres; the tool's
    long axis along ``x``, its lowest point at ``z = 0`` only for the sprayer; the caller re-centres)."""
    o = OVERLAP
    if kind == "hammer":
        L, s = p["length"], p["head_side"]
        return [_rod(0, 0.0, L - s + o, p["r"]),
                _box((L - s, -0.5 * p["head"], -0.5 * s), (L, 0.5 * p["head"], 0.5 * s))]
    if kind == "drill":
        L, r = p["length"], p["r"]
        gx0 = p["grip_at"] * L
        grip = _box((gx0, -0.5 * p["grip_y"], -r - p["grip_z"]), (gx0 + p["grip_x"], 0.5 * p["grip_y"], -r + 0.5 * r))
        bz = -r - p["grip_z"]
        bcx = gx0 + 0.5 * p["grip_x"]
        battery = _box((bcx - 0.5 * p["bat_x"], -0.5 * p["bat_y"], bz - p["bat_z"]),
                       (bcx + 0.5 * p["bat_x"], 0.5 * p["bat_y"], bz + o))
        chuck = _rod(0, L - o, L + p["chuck_len"], p["chuck_r"])
        return [_rod(0, 0.0, L, r), grip, battery, chuck]
    if kind == "spatula":
        L, r = p["length"], p["r"]
        t = p["blade_z"]
        return [_rod(0, 0.0, L + o, r),
                _box((L, -0.5 * p["blade_y"], -0.5 * t), (L + p["blade_x"], 0.5 * p["blade_y"], 0.5 * t))]
    if kind == "wrench":
        L, jx = p["length"], p["jaw_x"]
        z = 0.5 * p["bar_z"]
        bar = _box((jx - o, -0.5 * p["bar_y"], -z), (L - (jx - o if p["both"] else 0.0), 0.5 * p["bar_y"], z))
        jaw = lambda x0: _box((x0, -0.5 * p["jaw_y"], -z), (x0 + jx, 0.5 * p["jaw_y"], z))  # noqa: E731
        return [bar, jaw(0.0)] + ([jaw(L - jx)] if p["both"] else [])
    if kind == "sprayer":
        bx, by, H, k = p["body_x"], p["body_y"], p["height"], p["taper"]
        body = np.concatenate([_box((-0.5 * bx, -0.5 * by, 0.0), (0.5 * bx, 0.5 * by, 0.0))[::2],
                               _box((-0.5 * k * bx, -0.5 * k * by, H), (0.5 * k * bx, 0.5 * k * by, H))[::2]])
        neck = _rod(2, H - o, H + p["neck_h"], p["neck_r"])
        z0 = H + p["neck_h"] - o
        head = _box((-0.5 * p["head_x"] + p["reach"], -0.5 * p["head_y"], z0),
                    (0.5 * p["head_x"] + p["reach"], 0.5 * p["head_y"], z0 + p["head_z"]))
        return [body, neck, head]
    raise ValueError(f"unknown tool kind {kind!r}")
