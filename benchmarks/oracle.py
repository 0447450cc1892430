"""``python -m benchmarks.oracle``: which objects of a set the gripper can hold at all (an oracle search).

For every object: ``--poses`` seeded drops alone on the table, and in each resting pose the generator's
grasps on the complete mesh executed in MuJoCo (the ``--by-margin`` of largest analytic hold margin and
``--at-random`` others; :mod:`datagen.sim.oracle`). An object is holdable when most of its resting poses
are. ``python -m benchmarks.clutter --oracle DIR`` reads the result and reports completion over the
holdable objects beside completion over all.

Writes ``--out DIR``: ``objects.jsonl`` (one object per line, written as each ends: a rerun with the same
arguments resumes), ``config.json`` and ``summary.json`` (``holdable``: object name -> bool, and the
search per object). Prints a markdown table.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from regnet.cli import ArgumentParser, int_in, number_in, run
from regnet.core.atomic import write_text_atomic
from regnet.core.inputs import InputError


def build_parser() -> ArgumentParser:
    from datagen.sim.oracle import OracleConfig

    d = OracleConfig()
    p = ArgumentParser(prog="python -m benchmarks.oracle", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="run folder (created; a rerun with the same arguments resumes)")
    p.add_argument("--objects", default="ycb-novel", help="ycb-novel (default), ycb, procedural, random, hollow, val, tools, val-tools, or a folder of meshes")
    p.add_argument("--scale", type=float, default=1.0, help="factor from mesh file units to metres (for a folder)")
    p.add_argument("--cache", default=None, help="mesh / hull / decomposition cache folder (default as the generator's)")
    p.add_argument("--poses", type=int_in(1, 1000), default=d.poses, help=f"resting poses per object (default {d.poses})")
    p.add_argument("--by-margin", type=int_in(0, 1000), default=d.by_margin,
                   help=f"grasps executed per pose by analytic hold margin, largest first (default {d.by_margin})")
    p.add_argument("--at-random", type=int_in(0, 1000), default=d.at_random,
                   help=f"other grasps executed per pose, at random (default {d.at_random})")
    p.add_argument("--friction", type=number_in(0.0, 5.0, lo_open=True), default=1.0,
                   help="sliding friction of every contact, in (0, 5] (default 1.0, as benchmarks.clutter)")
    p.add_argument("--seed", type=int_in(0, 2**63 - 1), default=d.seed, help=f"base seed (default {d.seed})")
    p.add_argument("--gripper", metavar="NAME|FILE",
                   help="the hand whose grasps are searched: a preset or a GripperConfig JSON file (benchmarks.clutter "
                        "--gripper; default: REGNet's hand)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def read_holdable(path: str | os.PathLike, gripper=None) -> dict[str, bool]:
    """Object name -> holdable, from an oracle run folder (or its ``summary.json``); with ``gripper``, refuses a
    run made for another hand (its ``config.json``, where the summary has one beside it). Raises InputError."""
    p = Path(path)
    f = p / "summary.json" if p.is_dir() else p
    if gripper is not None and (f.parent / "config.json").exists():  # a summary file on its own names no hand
        from regnet.geometry import GripperConfig

        try:
            theirs = GripperConfig.from_dict(json.loads((f.parent / "config.json").read_text())["gripper"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise InputError(f"--oracle {path}: its config.json names no hand ({type(e).__name__})") from None
        if theirs != gripper:
            raise InputError(f"--oracle {path}: searched with another hand than --gripper's (run benchmarks.oracle "
                             "--gripper for it)")
    try:
        h = json.loads(f.read_text())["holdable"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"--oracle {path}: not a finished benchmarks.oracle run ({type(e).__name__})") from None
    if not isinstance(h, dict) or not all(isinstance(v, bool) for v in h.values()):
        raise InputError(f"--oracle {path}: its 'holdable' is not a map of object names to true / false")
    return h


def markdown(s: dict) -> str:
    rows = ["| object | holdable | holdable poses | grasps held / executed |", "|---|---|---|---|"]
    for r in s["objects"]:
        ex = sum(p["executed"] for p in r["poses"])
        held = sum(p["held"] for p in r["poses"])
        rows.append(f"| {r['name']} | {'yes' if r['holdable'] else 'no'} | {r['holdable_poses']} / {len(r['poses'])} "
                    f"| {held} / {ex} |")
    return "\n".join(rows)


def _main(args) -> int:
    from datagen.objects import ObjectError, make_object_set
    from datagen.sim.oracle import ObjectOracle, OracleConfig, PoseOracle, search_object
    from datagen.sim.physics import PhysicsConfig, object_physics
    from regnet.geometry import GripperConfig
    from regnet.geometry.presets import gripper_from_spec

    try:
        cfg = OracleConfig(poses=args.poses, by_margin=args.by_margin, at_random=args.at_random, seed=args.seed)
    except ValueError as e:
        raise InputError(f"--by-margin / --at-random: {e}") from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    try:
        objects = make_object_set(args.objects, args.scale, args.cache if args.cache else "default")
    except ObjectError as e:
        raise InputError(str(e)) from None
    physics = PhysicsConfig(friction=float(args.friction))
    gripper = GripperConfig() if not args.gripper else gripper_from_spec(args.gripper)
    run_cfg = {"oracle": cfg.to_dict(), "objects": args.objects, "scale": args.scale, "physics": physics.to_dict(),
               "gripper": gripper.to_dict()}
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    if cfg_path.exists():
        if json.loads(cfg_path.read_text()) != json.loads(json.dumps(run_cfg)):
            raise InputError(f"--out {out}: holds a run with other settings ({cfg_path}); use another folder")
    else:
        write_text_atomic(cfg_path, json.dumps(run_cfg, indent=1), "--out")
    log = out / "objects.jsonl"
    done: dict[str, dict] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            try:
                r = json.loads(line)
                ObjectOracle(r["name"], [PoseOracle(**p) for p in r["poses"]])
            except (ValueError, KeyError, TypeError):
                continue  # a line cut by an interruption: that object runs again
            done[r["name"]] = r
    from tqdm import tqdm

    names = list(objects.names)
    todo = [n for n in names if n not in done]
    bar = tqdm(total=len(names), initial=len(names) - len(todo), disable=args.no_progress, unit="object", file=sys.stderr)
    with open(log, "a") as fh:
        for n in todo:
            a = objects.get(n)
            try:
                ph = object_physics(a, physics, decompose=not objects.built_in, scale=objects.scale,
                                    cache_dir=objects.cache_dir)
            except ObjectError as e:
                raise InputError(str(e)) from None
            r = search_object(a, ph, gripper, physics, cfg).to_dict()
            fh.write(json.dumps(r) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            done[n] = r
            bar.update(1)
    bar.close()
    rows = [done[n] for n in names]
    s = {"objects_searched": len(rows), "holdable_objects": sum(r["holdable"] for r in rows),
         "holdable": {r["name"]: r["holdable"] for r in rows}, "objects": rows, "set": args.objects}
    write_text_atomic(out / "summary.json", json.dumps(s, indent=1), "--out")
    print(markdown(s))
    return 0


def main(argv=None) -> int:
    return run(build_parser(), argv, _main)


if __name__ == "__main__":
    sys.exit(main())
