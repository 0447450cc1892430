"""``python -m benchmarks.selection_study --data DIR [--weights W ...]``: which grasp goes first under each
setting of the selection (:class:`regnet.pipeline.selection.SelectionConfig`), on generator views.

The study behind the selection's defaults (docs/experiments.md). Run it on a validation split, never on the
test split the model card reports. Per view and checkpoint:

1. the detector's candidates as ``regnet.infer`` makes them (:meth:`GraspDetector.candidates`: the turned
   network passes, the view rule, objects, the fallback), given the view's world frame and camera, as
   ``regnet.evaluate`` does;
2. their two selection features, computed once (:func:`regnet.pipeline.selection.selection_features`: the antipodal
   score on the observed points, the share of the hand behind the observed surface);
3. for every rule, :meth:`GraspDetector.finish` (the ranking, per-object NMS, the full-resolution hand check)
   and the first grasps checked against the complete scene and the meshes (:func:`regnet.eval.protocol.check_top`).

The rules: every combination of ``--min-antipodal``, ``--max-hidden`` and ``--antipodal-weight`` (the other
settings, demotion factor and measuring, are SelectionConfig's defaults), and the network's order without
selection. The default rule is marked. A view where no object is found counts as a failure under every rule.

Prints a markdown table (a row per rule: first-grasp success and scene-collision-free share per checkpoint)
and writes ``--json PATH`` (every ``regnet.evaluate`` top-k figure per rule and checkpoint).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import sys
import time

from regnet.cli import ArgumentParser, int_in, run
from regnet.core.atomic import check_writable, write_text_atomic
from regnet.core.defaults import DEFAULT_VIEWS, DEFAULT_WEIGHTS, MAX_VIEWS
from regnet.eval.protocol import Tally, check_data_folder, check_top, load_view, view_inputs, views_to_evaluate
from datagen.grasps import mesh_collider_factory
from regnet.core.inputs import InputError

# numpy, torch, the detector and the selection rules are imported after the command line's checks.

NETWORK_ORDER = "network order (no selection)"
"""The name of the rule without selection."""
PAPER_FIGURES = ("collision_free_ratio", "antipodal_score", "predicted", "view_valid", "scene_valid")
"""The paper's figures over one network pass, which the study does not measure (``regnet.evaluate`` does)."""


def rule_name(cfg: SelectionConfig) -> str:
    """A rule's row label, e.g. ``antipodal >= 0.3, hidden <= 0, w 0.5``."""
    return f"antipodal >= {cfg.min_antipodal:g}, hidden <= {cfg.max_hidden:g}, w {cfg.antipodal_weight:g}"


def rule_grid(min_antipodal: list[float], max_hidden: list[float],
              antipodal_weight: list[float]) -> dict[str, SelectionConfig | None]:
    """The rules by name: every combination (SelectionConfig raises ValueError for a value out of range),
    then the network's order (None)."""
    from regnet.pipeline.selection import SelectionConfig

    rules: dict[str, SelectionConfig | None] = {}
    for a, h, w in itertools.product(min_antipodal, max_hidden, antipodal_weight):
        cfg = SelectionConfig(max_hidden=h, min_antipodal=a, antipodal_weight=w)
        rules[rule_name(cfg)] = cfg
    rules[NETWORK_ORDER] = None
    return rules


def study(det: GraspDetector, files: list[str], rules: dict[str, SelectionConfig | None], collider_for=None,
          progress: bool = False) -> dict[str, dict]:
    """``{rule: regnet.evaluate's top-k metrics}`` of ``det`` on the view files (steps 1-3 of the module)."""
    import numpy as np

    from regnet.pipeline.selection import SelectionConfig, selection_features

    tallies = {name: Tally() for name in rules}
    measuring = SelectionConfig()  # the features depend only on its measuring settings, shared by every rule
    t0 = time.perf_counter()
    for i, f in enumerate(files):
        view, scene = load_view(f)
        pts, col = view_inputs(view)
        collider = collider_for(scene) if collider_for is not None else None
        try:
            c = det.candidates(pts, col, T_world_input=np.eye(4), T_input_camera=view["camera_pose"].astype(np.float64))
        except InputError:  # no object on the table: no grasp, as regnet.infer would answer
            for t in tallies.values():
                t.add(Tally(views=1, top_mesh_checked=int(collider is not None)))
            continue
        feats = selection_features(c.grasps, c.points, det.gripper, c.T_world_camera, measuring,
                                   normal_points=c.capture.points)
        for name, cfg in rules.items():
            ranked = det.finish(c, cfg, features=feats).grasps
            tallies[name].add(check_top(ranked, scene["scene_points"], scene["scene_normals"], det.gripper,
                                        collider=collider))
        if progress:
            print(f"view {i + 1}/{len(files)}: {len(c.grasps)} candidates, {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)
    return {name: {k: v for k, v in t.metrics().items() if k not in PAPER_FIGURES} for name, t in tallies.items()}


def markdown(results: dict[str, dict[str, dict]], default: str) -> str:
    """Rows: rules; columns: first-grasp success / scene-collision-free share per checkpoint."""
    weights = list(results)
    lines = ["| rule | " + " | ".join(f"{w}: top-1 success / scene CF" for w in weights) + " |",
             "|---|" + "---|" * len(weights)]
    for rule in next(iter(results.values())):
        label = f"**{rule} (default)**" if rule == default else rule
        cells = [f"{100 * results[w][rule]['top1_success']:.1f}% / "
                 f"{100 * results[w][rule]['top1_scene_collision_free']:.1f}%" for w in weights]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _floats(p: ArgumentParser, flag: str, values: list[float]) -> list[float]:
    for v in values:
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            p.error(f"{flag} {v}: every value must be in [0, 1]")
    return values


def _body(args, p: ArgumentParser) -> int:
    grid = (_floats(p, "--min-antipodal", args.min_antipodal), _floats(p, "--max-hidden", args.max_hidden),
            _floats(p, "--antipodal-weight", args.antipodal_weight))
    if args.json:
        check_writable(args.json, "--json")
    check_data_folder(args.data, args.max_views)
    from regnet.model.checkpoint import load_checkpoint  # torch from here on, after the checks that need none
    from regnet.pipeline.detector import GraspDetector
    from regnet.pipeline.selection import SelectionConfig

    rules = rule_grid(*grid)
    files = views_to_evaluate(args.data, args.max_views)
    if not args.weights:
        args.weights = [str(DEFAULT_WEIGHTS)]
    models = [(w, load_checkpoint(w)[0]) for w in args.weights]  # a CheckpointError: one line, exit 2
    coll = None if args.no_mesh_check else mesh_collider_factory(args.data, models[0][1].gripper)
    results = {}
    for w, m in models:
        print(f"{w}: {len(files)} views, {len(rules)} rules", file=sys.stderr, flush=True)
        results[w] = study(GraspDetector(m, views=args.views), files, rules, coll, progress=not args.quiet)
    default = rule_name(SelectionConfig())
    print(markdown(results, default if default in rules else ""))
    if args.json:
        out = {"data": os.path.abspath(args.data), "views": len(files), "detector_views": args.views,
               "default_rule": default, "rules": {k: None if v is None else dataclasses.asdict(v)
                                                  for k, v in rules.items()},
               "results": results}
        write_text_atomic(args.json, json.dumps(out, indent=1), "--json")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Exit 0, or 2 with one line on stderr for bad input or files."""
    p = ArgumentParser(prog="python -m benchmarks.selection_study",
                       description="First-grasp figures of the detector under a grid of selection settings.")
    p.add_argument("--data", required=True, help="generator output folder (a validation split)")
    p.add_argument("--weights", nargs="+", metavar="W", help="checkpoints (default: the shipped weights)")
    p.add_argument("--max-views", type=int, default=0, help="only the first N views (0 = all)")
    p.add_argument("--min-antipodal", nargs="+", type=float, default=[0.0, 0.3, 0.5], metavar="A",
                   help="SelectionConfig.min_antipodal values (default 0 0.3 0.5)")
    p.add_argument("--max-hidden", nargs="+", type=float, default=[0.0, 0.05, 1.0], metavar="H",
                   help="SelectionConfig.max_hidden values (1 = no seen-free check; default 0 0.05 1)")
    p.add_argument("--antipodal-weight", nargs="+", type=float, default=[0.0, 0.25, 0.5, 0.75], metavar="W",
                   help="SelectionConfig.antipodal_weight values (default 0 0.25 0.5 0.75)")
    p.add_argument("--views", type=int_in(1, MAX_VIEWS), default=DEFAULT_VIEWS,
                   help=f"the detector's network passes per tile, 1 to {MAX_VIEWS} (infer --views, default "
                        f"{DEFAULT_VIEWS})")
    p.add_argument("--no-mesh-check", action="store_true", help="success against the scene cloud, not the meshes")
    p.add_argument("--quiet", action="store_true", help="no per-view progress on stderr")
    p.add_argument("--json", metavar="PATH", help="write every figure here")
    return run(p, argv, lambda args: _body(args, p))


if __name__ == "__main__":
    raise SystemExit(main())
