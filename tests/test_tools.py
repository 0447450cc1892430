"""Tests of the procedural tools (``datagen.tools``) and the ``tools`` / ``val-tools`` object sets."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")

from datagen.objects import (  # noqa: E402
    NAMED_SETS, TOOLS_TRAIN, TOOLS_VAL, ObjectError, make_object_set, procedural_asset, tool_asset,
)
from datagen.tools import TOOL_DENSITY, TOOL_KINDS, tool_parts, tool_shape  # noqa: E402


def _overlap_radius(a: np.ndarray, b: np.ndarray) -> float:
    """The radius of the largest ball inside both convex hulls of ``a`` and ``b`` (P, 3), metres (0 when
    they are apart): a linear programme over the hulls' half-spaces."""
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull

    eq = np.concatenate([ConvexHull(a).equations, ConvexHull(b).equations])  # n . x + d <= 0 inside, |n| = 1
    res = linprog([0.0, 0.0, 0.0, -1.0], A_ub=np.column_stack([eq[:, :3], np.ones(len(eq))]), b_ub=-eq[:, 3],
                  bounds=[(None, None)] * 3 + [(0.0, None)])
    return float(res.x[3]) if res.status == 0 else 0.0


def test_same_index_same_tool_and_the_kinds_cycle() -> None:
    a, b = tool_asset(11), tool_asset(11)
    assert np.array_equal(a.vertices, b.vertices) and all(np.array_equal(p, q) for p, q in zip(a.parts, b.parts))
    assert a.density == b.density == tool_shape(11)[1]["density"]
    assert tool_shape(1) != tool_shape(6)  # same kind (drill), another draw
    assert [tool_shape(i)[0] for i in range(5)] == list(TOOL_KINDS)
    assert procedural_asset("tool_0011").name == "tool_0011"
    with pytest.raises(ValueError, match="index"):
        tool_shape(-1)
    with pytest.raises(ValueError, match="kind"):
        tool_parts("saw", {})


def test_sizes_and_densities_per_kind() -> None:
    for i in range(TOOLS_VAL.stop):
        kind, p = tool_shape(i)
        a = tool_asset(i)
        ext = np.sort(a.extent)  # smallest, middle, longest side
        assert TOOL_DENSITY[0] <= a.density <= TOOL_DENSITY[1], i
        if kind == "hammer":
            assert 0.18 <= ext[2] <= 0.28 + 1e-9 and 0.08 <= ext[1] <= 0.12 + 1e-9, i
        elif kind == "drill":
            assert 0.14 <= ext[2] <= 0.24 + 1e-9 and ext[0] <= 0.07 + 1e-9, i  # long, and 7 cm across at most
        elif kind == "spatula":
            assert 0.002 <= p["blade_z"] <= 0.006 and 0.18 <= ext[2] <= 0.31 + 1e-9, i  # a thin flat blade
        elif kind == "wrench":
            assert ext[0] <= 0.012 + 1e-9 and 0.14 <= ext[2] <= 0.24 + 1e-9, i  # flat
        else:
            assert 0.20 <= ext[2] <= 0.29 + 1e-9 and p["taper"] < 1, i  # body, neck and head
        # every part fits an 8 cm opening across one of its sides (something of it can be grasped)
        assert min(np.sort(q.max(0) - q.min(0))[0] for q in a.parts) < 0.08, i


def test_sets_are_disjoint_named_and_described() -> None:
    tools, val = make_object_set("tools"), make_object_set("val-tools")
    assert {"tools", "val-tools"} <= set(NAMED_SETS) and tools.built_in and val.built_in
    assert len(tools.names) == len(TOOLS_TRAIN) == 160 and len(val.names) == len(TOOLS_VAL) == 40
    assert not set(tools.names) & set(val.names)
    assert not {repr(tool_shape(i)) for i in TOOLS_VAL} & {repr(tool_shape(i)) for i in TOOLS_TRAIN}
    assert tools.split_description()["use"] == "training" and tools.split_description()["tool_indices"] == [0, 160]
    assert "validation" in val.split_description()["use"] and val.split_description()["tool_indices"] == [160, 200]
    assert not set(tools.names) & set(make_object_set("val").names)
    with pytest.raises(ObjectError, match="tool"):
        make_object_set("toolz")  # not a set and not a folder: the message lists the sets


def test_the_parts_are_the_mesh_connected_and_centred() -> None:
    for i in range(10):
        a = tool_asset(i)
        m = trimesh.Trimesh(a.vertices, a.faces, process=False)
        hulls = [trimesh.convex.convex_hull(p) for p in a.parts]
        assert m.volume == pytest.approx(sum(h.volume for h in hulls), rel=1e-6)  # the mesh is the parts' surfaces
        vols = np.array([h.volume for h in hulls])
        com = (np.array([h.center_mass for h in hulls]) * vols[:, None]).sum(0) / vols.sum()
        assert np.abs(com).max() < 1e-9  # the frame origin is the simulation's centre of mass
        # each part overlaps another (a ball of 0.4 mm fits in both: the 1 mm overlap), none is loose
        for j, p in enumerate(a.parts):
            assert max(_overlap_radius(p, o) for k, o in enumerate(a.parts) if k != j) > 4e-4, (i, j)


def test_the_simulated_mass_is_the_tools_own_density() -> None:
    pytest.importorskip("mujoco")
    from datagen.sim.physics import PhysicsConfig, object_physics

    cfg = PhysicsConfig()
    a = tool_asset(1)
    ob = object_physics(a, cfg, decompose=False, cache_dir=None)
    assert len(ob.parts) == len(a.parts) == 4 and ob.mass_source == "density"
    assert ob.mass == pytest.approx(min(a.density * sum(ob.volumes), cfg.mass_range[1]), rel=1e-9)
    other = object_physics(replace(a, name="x", density=None), cfg, decompose=False, cache_dir=None)
    assert other.mass == pytest.approx(cfg.density * sum(other.volumes), rel=1e-9) != ob.mass


def test_a_heavy_hammer_slips_from_its_handle_end_and_holds_at_its_centre_of_mass() -> None:
    """Where the weight hangs from the closing axis: the same grasp on the same handle holds the hammer
    made of light wood and slips when it is dense, while a grasp over its centre of mass holds both."""
    pytest.importorskip("mujoco")
    from datagen.sim.physics import PhysicsConfig, object_physics
    from datagen.sim.world import SimWorld
    from regnet.geometry import GripperConfig

    g, cfg = GripperConfig(), PhysicsConfig()
    assert tool_shape(0)[0] == "hammer"
    out = {}
    for density in (300.0, 1300.0):
        h = replace(tool_asset(0), name=f"hammer_{density:.0f}", density=density)
        ob = object_physics(h, cfg, decompose=False, cache_dir=None)
        T = np.eye(4)
        T[2, 3] = -h.vertices[:, 2].min() + 0.0005
        handle = h.parts[0]
        mid = 0.5 * (handle.min(0) + handle.max(0))
        for where, x in (("centre of mass", 0.0), ("handle end", handle.min(0)[0] + 0.02)):
            w = SimWorld([ob], T[None], g, cfg)
            w.settle()
            G = np.eye(4)  # from above, closing across the handle
            G[:3, :3] = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)
            G[:3, 3] = [x, mid[1], mid[2] + T[2, 3] + g.depth - 0.015]
            out[density, where] = w.execute(G)
    assert out[300.0, "handle end"].success and out[300.0, "centre of mass"].success, out
    assert out[1300.0, "centre of mass"].success, out
    assert not out[1300.0, "handle end"].success and out[1300.0, "handle end"].reason == "slipped during lift", out
