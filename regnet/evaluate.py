"""``python -m regnet.evaluate``: the paper's grasp metrics on generator test views.

For every view (protocol of the authors' evaluation code, official code notes §9):

1. predictions: the model's grasps with refined score > 0.5 (``detect``);
2. view-valid: collision-free against the observed cloud (no point inside the
   palm or fingers) with at least 16 points in the closing area, and the
   fingertips above the table;
3. scene check: the view-valid grasps against the complete scene cloud: a
   grasp is collision-free when no scene point lies in its palm or fingers;
   its antipodal score is mean |n_y| over the left contact points times mean
   |n_y| over the right ones, from the scene's exact normals.

Collision-free ratio = sum(scene-valid) / sum(view-valid); antipodal score =
sum(antipodal of scene-valid) / sum(view-valid) (a colliding grasp counts 0);
both are ratios of sums over all views, overall and per scene type (simple 1-5
objects, semi-dense 6-10, dense 11+, stacked). A stricter second metric checks
the palm and fingers of every view-valid grasp against the scene's object
meshes and the table with python-fcl (mesh collision-free ratio). Markdown on stdout, ``--json``
writes the same figures with ``collision_free_ratio`` and ``antipodal_score``
of the evaluated model at the top level.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from .baselines import antipodal_scores
from .checkpoint import CheckpointError, load_checkpoint
from .data import view_files
from .geometry.grasp_set import GraspSet
from .geometry.gripper import GripperConfig
from .postprocess import gripper_counts, tips_above_table


@dataclass
class Tally:
    predicted: int = 0
    view_valid: int = 0
    scene_valid: int = 0
    antipodal: float = 0.0
    mesh_valid: int = 0
    mesh_checked: int = 0  # view-valid grasps that went through the mesh check

    def add(self, o: "Tally") -> None:
        for k in ("predicted", "view_valid", "scene_valid", "antipodal", "mesh_valid", "mesh_checked"):
            setattr(self, k, getattr(self, k) + getattr(o, k))

    def metrics(self) -> dict[str, float]:
        d = max(1, self.view_valid)
        out = {"collision_free_ratio": self.scene_valid / d, "antipodal_score": self.antipodal / d,
               "predicted": self.predicted, "view_valid": self.view_valid, "scene_valid": self.scene_valid}
        if self.mesh_checked:
            out["mesh_collision_free_ratio"] = self.mesh_valid / max(1, self.mesh_checked)
        return out


def scene_type_of(scene: dict) -> str:
    t = str(scene.get("scene_type", "mixed"))
    if t != "mixed":
        return t
    n = len(scene.get("object_names", ()))
    return "simple" if n <= 5 else "semi-dense" if n <= 10 else "dense"


def evaluate_grasps(grasps: GraspSet, view_points: np.ndarray, scene_points: np.ndarray, scene_normals: np.ndarray,
                    gripper: GripperConfig, table_z: float = 0.0, min_closing_points: int = 16, collider=None) -> Tally:
    """The metrics' counts for one view's predictions."""
    t = Tally(predicted=len(grasps))
    if len(grasps) == 0:
        return t
    counts = gripper_counts(view_points, grasps, gripper)
    tips = grasps.centers + grasps.approach * gripper.depth  # fingertip line centre
    above = tips_above_table(tips[:, 2], gripper, table_z)
    ok = (counts[:, :3].sum(1) == 0) & (counts[:, 3] >= min_closing_points) & above
    vv = grasps[ok]
    t.view_valid = len(vv)
    if len(vv) == 0:
        return t
    if collider is not None:  # the stricter metric: palm and fingers against the object meshes and table (fcl)
        t.mesh_checked = len(vv)
        t.mesh_valid = int(sum(not collider.collides(vv.centers[i], vv.rotations[i]) for i in range(len(vv))))
    sc = gripper_counts(scene_points, vv, gripper)
    free = sc[:, :3].sum(1) == 0
    t.scene_valid = int(free.sum())
    if free.any():
        t.antipodal = float(antipodal_scores(scene_points, scene_normals, vv[free], gripper).sum())
    return t


def _load_view(path: str) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as d:
        view = {k: d[k] for k in d.files}
    sf = os.path.join(os.path.dirname(path), str(view["scene_file"]))
    with np.load(sf, allow_pickle=False) as d:
        scene = {k: d[k] for k in d.files}
    return view, scene


def mesh_collider_factory(data_root: str, gripper: GripperConfig):
    """``scene dict -> collider`` using the generator's meshes (python-fcl), or None when unavailable."""
    try:
        from datagen.grasps import SceneCollider
        from datagen.objects import NAMED_SETS, make_object_set
    except ImportError:
        return None
    man = os.path.join(data_root, "manifest.json")
    if not os.path.exists(man):
        return None
    with open(man) as f:
        m = json.load(f)
    objs = m.get("objects", {})
    kind = objs.get("kind")
    if kind not in NAMED_SETS:
        return None
    oset = make_object_set(kind, float(objs.get("scale", 1.0)))
    ws = m.get("config", {}).get("scene", {})

    def build(scene: dict):
        assets = [oset.get(str(n)) for n in scene["object_names"]]
        return SceneCollider(assets, scene["object_poses"].astype(np.float64), float(ws.get("table_half_extent", 0.4)),
                             float(ws.get("table_thickness", 0.05)), gripper)

    return build


def run(files: list[str], predict, gripper: GripperConfig, collider_for=None) -> dict:
    """Evaluates ``predict(points, colors) -> GraspSet`` on view files."""
    total, per_type = Tally(), defaultdict(Tally)
    for f in files:
        view, scene = _load_view(f)
        col = view["colors"]
        col = col / 255.0 if col.dtype == np.uint8 else col
        gs = predict(view["points"].astype(np.float32), col.astype(np.float32))
        collider = collider_for(scene) if collider_for is not None else None
        t = evaluate_grasps(gs, view["points"], scene["scene_points"], scene["scene_normals"], gripper, collider=collider)
        total.add(t)
        per_type[scene_type_of(scene)].add(t)
    return {**total.metrics(), "views": len(files), "per_scene_type": {k: v.metrics() for k, v in sorted(per_type.items())}}


def markdown(results: dict[str, dict]) -> str:
    types = sorted({t for r in results.values() for t in r["per_scene_type"]})
    head = ("| method | collision-free ratio | antipodal score | mesh collision-free | "
            + " | ".join(f"{t} CF / AS" for t in types) + " |")
    lines = [head, "|" + "---|" * (4 + len(types))]
    for name, r in results.items():
        mesh = f"{100 * r['mesh_collision_free_ratio']:.2f}%" if "mesh_collision_free_ratio" in r else "-"
        cells = [f"{100 * r['collision_free_ratio']:.2f}% | {r['antipodal_score']:.4f} | {mesh}"]
        for t in types:
            m = r["per_scene_type"].get(t)
            cells.append(f"{100 * m['collision_free_ratio']:.1f}% / {m['antipodal_score']:.3f}" if m else "-")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m regnet.evaluate", description="REGNet metrics on generator views.")
    p.add_argument("--data", required=True, help="generator output folder (the test split)")
    p.add_argument("--weights", nargs="+", metavar="W",
                   help="checkpoints to evaluate on the same views, one row each; the first is the JSON's top level "
                        "(default: the shipped weights)")
    p.add_argument("--baseline", action="store_true", help="also evaluate the sample-and-evaluate baseline")
    p.add_argument("--max-views", type=int, default=0, help="evaluate only the first N views (0 = all)")
    p.add_argument("--no-mesh-check", action="store_true", help="skip the stricter fcl check against the meshes")
    p.add_argument("--score-threshold", type=float, default=0.5, help="keep predictions scoring above it (paper: 0.5)")
    p.add_argument("--json", metavar="PATH")
    args = p.parse_args(argv)
    files = view_files(args.data)
    if not files:
        p.error(f"no generator view files (*_view_*.npz) under --data {args.data}")
    if args.max_views:
        files = files[: args.max_views]
    if not args.weights:
        from .infer import DEFAULT_WEIGHTS

        args.weights = [str(DEFAULT_WEIGHTS)]  # the shipped weights
    models = []
    for w in args.weights:
        try:
            models.append((w, load_checkpoint(w)[0]))
        except CheckpointError as e:
            print(f"regnet.evaluate: {e}", file=sys.stderr)
            return 2
    model = models[0][1]
    coll = None if args.no_mesh_check else mesh_collider_factory(args.data, model.gripper)
    results = {}
    for w, m in models:
        name = f"REGNet ({m.config.variant})" + (f" {w}" if len(models) > 1 else "")
        results[name] = run(files, lambda pts, col, m=m: m.detect(pts, col, score_threshold=args.score_threshold),
                            m.gripper, coll)
    if args.baseline:
        from .baselines import sample_and_evaluate

        results["sample-and-evaluate"] = run(files, lambda pts, col: sample_and_evaluate(pts, model.gripper),
                                             model.gripper, coll)
    print(markdown(results))
    if args.json:
        first = next(iter(results.values()))
        with open(args.json, "w") as f:
            json.dump({"collision_free_ratio": first["collision_free_ratio"], "antipodal_score": first["antipodal_score"],
                       "methods": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
