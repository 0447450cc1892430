"""``python -m benchmarks.label_agreement``: how well a grasp label predicts what MuJoCo's execution says.

Reads executed labels (``python -m datagen.hold_labels --method sim``: each grasp's outcome in the
simulation of ``benchmarks.clutter``) and, for the same grasps of the same generated scenes, computes the
analytic hold test (:func:`datagen.sim.wrench.hold_margins`) and reads the generator's geometric label (the
antipodal score). For each label it reports, by folds of objects (every grasp of an object in one fold, the
objects dealt to ``--folds`` folds by a hash of their names), never by scenes or rounds:

* ROC AUC of the label's score against "held" (pooled, and the mean and spread over folds);
* the accuracy of the label's own verdict (the analytic margin above 1; the geometric label has none: its
  grasps are all "good", so its accuracy is the held rate);
* the accuracy and reliability of a probability fitted on the other folds' objects (a logistic model of
  "held" on ``log margin``): what a network trained on these labels can be asked to predict.

Writes ``--json`` with every figure and the per-object table.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from regnet.cli import ArgumentParser, int_in, run
from regnet.core.atomic import write_text_atomic
from regnet.core.inputs import InputError, check_folder
from regnet.eval.protocol import roc_auc


def object_fold(name: str, folds: int) -> int:
    """The fold of an object: a hash of its name (stable across runs and machines)."""
    return int(hashlib.sha1(name.encode()).hexdigest()[:8], 16) % folds


def fit_logistic(x: np.ndarray, y: np.ndarray, iters: int = 200) -> tuple[float, float]:
    """``(a, b)`` of ``P(y) = 1 / (1 + exp(-(a + b x)))`` by Newton's method with a small ridge."""
    a = b = 0.0
    X = np.column_stack([np.ones_like(x), x])
    w = np.zeros(2)
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-(X @ w)))
        g = X.T @ (p - y) + 1e-3 * w
        H = (X * (p * (1 - p))[:, None]).T @ X + 1e-3 * np.eye(2)
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-9:
            break
    a, b = w
    return float(a), float(b)


def log_margin(m: np.ndarray) -> np.ndarray:
    """The analytic margin on a log scale, failures (0) at -5 (margins are clipped to [e^-4, e^4])."""
    m = np.asarray(m, np.float64)
    return np.where(m > 0, np.log(np.clip(m, np.exp(-4.0), np.exp(4.0))), -5.0)


def reliability(p: np.ndarray, y: np.ndarray, bins: int = 5) -> list[dict]:
    """Rows ``{range, n, mean_p, held}`` of a reliability table over equal-width bins of ``p``."""
    out = []
    edges = np.linspace(0.0, 1.0, bins + 1)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (p >= lo) & ((p < hi) if hi < 1.0 else (p <= hi))
        if sel.any():
            out.append({"range": f"{lo:.1f}-{hi:.1f}", "n": int(sel.sum()), "mean_p": round(float(p[sel].mean()), 3),
                        "held": round(float(y[sel].mean()), 3)})
    return out


def collect(sim_dirs: list[Path], data_dirs: list[Path]) -> dict[str, np.ndarray]:
    """Every executed grasp of ``sim_dirs[i]`` (scenes of ``data_dirs[i]``) with its outcome, object, the
    generator's antipodal score and the analytic test's margin and verdict."""
    from datagen.hold_labels import _physics, read_scene
    from datagen.objects import make_object_set
    from datagen.sim.physics import PhysicsConfig
    from datagen.sim.wrench import HOLD_REASONS, hold_margins
    from regnet.core.inputs import read_json
    from regnet.geometry import GripperConfig
    from regnet.io.labels import hold_label_lines

    rows: dict[str, list] = {k: [] for k in ("held", "reason", "object", "dataset", "antipodal", "margin", "verdict")}
    for sim, data in zip(sim_dirs, data_dirs):
        manifest = read_json(data / "manifest.json", "--data", what="generator manifest")
        run_cfg = read_json(sim / "config.json", "--sim", what="labels configuration")
        if run_cfg.get("labels", {}).get("method") != "sim":
            raise InputError(f"--sim {sim}: not executed labels (python -m datagen.hold_labels --method sim)")
        if run_cfg.get("data", {}).get("seed") != manifest.get("seed"):
            raise InputError(f"--sim {sim}: labels of another dataset than --data {data}")
        gripper = GripperConfig.from_dict(manifest["gripper"])
        physics = PhysicsConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in run_cfg["physics"].items()})
        spec = manifest["objects"]
        objects = make_object_set(str(spec["kind"]), float(spec.get("scale", 1.0)))
        cache: dict = {}
        surfaces: dict = {}
        for idx, line in sorted(hold_label_lines(sim).items()):
            if not line["grasp"]:
                continue
            sc = read_scene(data, idx)
            _physics(sc, objects, physics, cache)
            g = np.asarray(line["grasp"], np.int64)
            m = hold_margins([cache[n] for n in sc.names], sc.poses, sc.grasp_poses[g], gripper, physics, surfaces=surfaces,
                             obstacles=sc.obstacles)
            rows["held"] += [bool(s) for s in line["success"]]
            rows["reason"] += list(line["reason"])
            rows["object"] += [sc.names[int(k) - 1] for k in sc.grasp_object_id[g]]
            rows["dataset"] += [str(data)] * len(g)
            rows["antipodal"] += sc.grasp_scores[g].tolist()
            rows["margin"] += m.margin.tolist()
            rows["verdict"] += [HOLD_REASONS[int(r)] for r in m.reason]
    return {k: np.asarray(v) for k, v in rows.items()}


def agreement(rows: dict[str, np.ndarray], folds: int) -> dict:
    """The figures of the module docstring."""
    y = rows["held"].astype(bool)
    fold = np.array([object_fold(o, folds) for o in rows["object"]])
    lm = log_margin(rows["margin"])
    p = np.zeros(len(y))
    per_fold = []
    for f in range(folds):
        te = fold == f
        if not te.any():
            continue
        a, b = fit_logistic(lm[~te], y[~te].astype(float))
        p[te] = 1.0 / (1.0 + np.exp(-(a + b * lm[te])))
        per_fold.append({"fold": f, "grasps": int(te.sum()), "objects": int(len(set(rows["object"][te]))),
                         "held": round(float(y[te].mean()), 3),
                         "auc_analytic": round(roc_auc(lm[te], y[te]), 3), "auc_antipodal": round(roc_auc(rows["antipodal"][te], y[te]), 3),
                         "accuracy_margin_above_1": round(float(((rows["margin"][te] > 1.0) == y[te]).mean()), 3),
                         "accuracy_calibrated": round(float(((p[te] > 0.5) == y[te]).mean()), 3)})

    def spread(key: str) -> dict:
        v = np.array([r[key] for r in per_fold], float)
        v = v[np.isfinite(v)]
        return {"mean": round(float(v.mean()), 3), "std": round(float(v.std()), 3)}

    objects = sorted(set(rows["object"]))
    per_object = []
    for o in objects:
        s = rows["object"] == o
        per_object.append({"object": o, "grasps": int(s.sum()), "held": round(float(y[s].mean()), 3),
                           "analytic_holds": round(float((rows["margin"][s] > 1.0).mean()), 3),
                           "auc_analytic": round(roc_auc(lm[s], y[s]), 3)})
    verdicts = {}
    for v in sorted(set(rows["verdict"])):
        s = rows["verdict"] == v
        verdicts[v] = {"grasps": int(s.sum()), "held": round(float(y[s].mean()), 3)}
    reasons = {r: int((rows["reason"] == r).sum()) for r in sorted(set(rows["reason"]))}
    return {
        "grasps": int(len(y)), "objects": len(objects), "datasets": sorted(set(rows["dataset"])), "held": round(float(y.mean()), 4),
        "folds": folds,
        "auc_analytic": {"pooled": round(roc_auc(lm, y), 4), **spread("auc_analytic")},
        "auc_antipodal": {"pooled": round(roc_auc(rows["antipodal"], y), 4), **spread("auc_antipodal")},
        "accuracy_margin_above_1": {"pooled": round(float(((rows["margin"] > 1.0) == y).mean()), 4), **spread("accuracy_margin_above_1")},
        "accuracy_calibrated": {"pooled": round(float(((p > 0.5) == y).mean()), 4), **spread("accuracy_calibrated")},
        "reliability_calibrated": reliability(p, y),
        "analytic_verdicts": verdicts, "executed_outcomes": reasons, "per_fold": per_fold, "per_object": per_object,
    }


def markdown(s: dict) -> str:
    lines = [f"{s['grasps']} executed grasps of {s['objects']} objects, {100 * s['held']:.1f}% held; {s['folds']} folds of objects",
             "", "| label | ROC AUC pooled | by fold (mean +- std) | accuracy pooled | by fold |", "|---|---|---|---|---|"]
    lines.append(f"| analytic margin | {s['auc_analytic']['pooled']:.3f} | {s['auc_analytic']['mean']:.3f} +- {s['auc_analytic']['std']:.3f} | "
                 f"{s['accuracy_margin_above_1']['pooled']:.3f} (margin > 1) | {s['accuracy_margin_above_1']['mean']:.3f} +- {s['accuracy_margin_above_1']['std']:.3f} |")
    lines.append(f"| analytic, calibrated on the other folds | | | {s['accuracy_calibrated']['pooled']:.3f} | "
                 f"{s['accuracy_calibrated']['mean']:.3f} +- {s['accuracy_calibrated']['std']:.3f} |")
    lines.append(f"| geometric (antipodal score) | {s['auc_antipodal']['pooled']:.3f} | {s['auc_antipodal']['mean']:.3f} +- {s['auc_antipodal']['std']:.3f} | "
                 f"{s['held']:.3f} (every grasp 'good') | |")
    lines += ["", "| analytic verdict | grasps | held in MuJoCo |", "|---|---|---|"]
    lines += [f"| {k} | {v['grasps']} | {100 * v['held']:.1f}% |" for k, v in s["analytic_verdicts"].items()]
    lines += ["", "| calibrated P(held) | grasps | mean P | held |", "|---|---|---|---|"]
    lines += [f"| {r['range']} | {r['n']} | {r['mean_p']:.2f} | {r['held']:.2f} |" for r in s["reliability_calibrated"]]
    return "\n".join(lines)


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="python -m benchmarks.label_agreement", description=__doc__.split("\n\n")[0])
    p.add_argument("--sim", nargs="+", required=True, metavar="DIR", help="executed labels folders (datagen.hold_labels --method sim)")
    p.add_argument("--data", nargs="+", required=True, metavar="DIR", help="their generator folders, in the same order")
    p.add_argument("--folds", type=int_in(2, 50), default=5, help="folds of objects (default 5)")
    p.add_argument("--json", help="write every figure here")
    return p


def _main(args) -> int:
    if len(args.sim) != len(args.data):
        raise InputError(f"--sim names {len(args.sim)} folders and --data {len(args.data)}: give one generator folder per labels folder")
    for flag, dirs in (("--sim", args.sim), ("--data", args.data)):
        for d in dirs:
            check_folder(d, flag)
    rows = collect([Path(d) for d in args.sim], [Path(d) for d in args.data])
    if not len(rows["held"]):
        raise InputError("--sim: no executed grasps in these folders")
    s = agreement(rows, args.folds)
    if args.json:
        write_text_atomic(args.json, json.dumps(s, indent=1), "--json")
    print(markdown(s))
    return 0


def main(argv=None) -> int:
    return run(build_parser(), argv, _main)


if __name__ == "__main__":
    sys.exit(main())
