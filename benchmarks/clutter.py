"""``python -m benchmarks.clutter``: closed-loop clutter removal in MuJoCo (the paper's Table IV, simulated).

Each round places objects on the table (``--protocol paper``: 10 dropped in a pile, up to 15 attempts;
``--protocol vgn --scene pile|packed``: VGN / GIGA's 5 objects, a round ends after 2 failures in a row;
``--protocol single``: one object, its first grasp only),
shows the method one noisy depth image of the scene per attempt (the generator's sensor model), executes
the FIRST grasp it returns with a simulated hand of the ``GripperConfig`` (pre-grasp, approach, close,
lift 10 cm, hold 1 s) and removes what it lifted. :mod:`datagen.sim` holds the simulation and the
protocols; docs/evaluation.md describes them and the figures.

Writes ``--out DIR``: ``rounds.jsonl`` (one finished round per line, written as each round ends: a rerun
with the same arguments resumes after the last finished round and gives the same figures),
``config.json`` and ``summary.json``; ``--render DIR`` writes one picture per attempt into ``DIR``, and
``--frames DIR`` the depth image and colour image the method was given (``depth_RRRR_KK.npy``, uint16
millimetres, and ``color_RRRR_KK.png``, with the camera's ``intrinsics.txt``: real-like frames for
``python -m benchmarks.real DIR --intrinsics $(cat DIR/intrinsics.txt)`` and ``regnet.infer``).
Prints a markdown table of the figures; ``--json PATH`` writes them too.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from regnet.cli import ArgumentParser, add_gripper_flags, add_hold_flags, check_hold_flags, int_in, number_in, run
from regnet.core.atomic import check_writable, write_text_atomic
from regnet.core.defaults import DEFAULT_MIN_HOLD, HOLD_MODEL_AUTO
from regnet.core.inputs import CheckpointError, InputError, read_json

PROTOCOL_NAMES = ("paper", "vgn", "single")
MAX_ROUNDS = 100000


def build_parser() -> ArgumentParser:
    from datagen.config import CAMERAS, PLACEMENTS

    p = ArgumentParser(prog="python -m benchmarks.clutter", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="run folder (created; a rerun with the same arguments resumes)")
    p.add_argument("--protocol", choices=PROTOCOL_NAMES, default="paper",
                   help="paper: 10 objects, up to 15 attempts; vgn: 5 objects, 2 failures in a row end a round; "
                        "single: one object, one attempt")
    p.add_argument("--scene", choices=("pile", "packed"), default="pile", help="with --protocol vgn: pile or packed")
    p.add_argument("--rounds", type=int_in(1, MAX_ROUNDS), default=10, help=f"rounds (1 to {MAX_ROUNDS:,}, default 10)")
    p.add_argument("--method", default="regnet",
                   help="regnet, baseline, random, or module:function (default regnet); module:function IMPORTS AND RUNS "
                        "that Python code: give only code you trust")
    p.add_argument("--weights", default=None, help="regnet's checkpoint (default: the shipped weights; with --gripper panda the Panda's own)")
    add_hold_flags(p, what="regnet's grasps")
    p.add_argument("--max-torque", type=number_in(0.0, 100.0, lo_open=True), default=None, metavar="R",
                   help="regnet's torque check: demote grasps whose estimated gravity torque about the closing axis "
                        "exceeds R times the fingers' torsional capacity (regnet.pipeline.selection; default: off)")
    add_gripper_flags(p, what="the hand the simulation executes with (its size, body and grip force) and regnet "
                              "checks its proposals with")
    p.add_argument("--objects", default="ycb-novel", help="ycb-novel (default), ycb, procedural, random, hollow, val, tools, val-tools, or a folder of meshes")
    p.add_argument("--scale", type=float, default=1.0, help="factor from mesh file units to metres (for a folder)")
    p.add_argument("--cache", default=None, help="mesh / hull / decomposition cache folder (default as the generator's)")
    p.add_argument("--camera", choices=sorted(CAMERAS), default="kinect_v2", help="camera model (default kinect_v2)")
    p.add_argument("--placement", choices=sorted(PLACEMENTS), default="kinect_v2", help="camera placement (default kinect_v2)")
    p.add_argument("--friction", type=number_in(0.0, 5.0, lo_open=True), default=1.0,
                   help="sliding friction of every contact, in (0, 5] (default 1.0)")
    p.add_argument("--stereo-effects", action="store_true",
                   help="the d415 / d435's active-stereo effects in the depth image (as the generator's real2 preset)")
    p.add_argument("--frames", metavar="DIR", default=None,
                   help="write each attempt's depth (uint16 mm .npy) and colour image (.png) into DIR (created)")
    p.add_argument("--avoid-failed", action="store_true",
                   help="execute the first grasp not within 3 cm / 30 deg of one that failed earlier in the round "
                        "(default: always the first grasp, as the published protocols)")
    p.add_argument("--give-up-after", type=int_in(0, 1000), default=0, metavar="N",
                   help="skip grasps whose closing centre is within half the gripper's opening of N grasps that "
                        "failed earlier in the round (0: never, the default, as the published protocols)")
    p.add_argument("--give-up-object", type=int_in(0, 1000), default=0, metavar="N",
                   help="skip grasps that would close on an object N grasps already failed on in the round (the "
                        "object whose surface is nearest the closing centre; 0: never, the default)")
    p.add_argument("--oracle", metavar="DIR", default=None,
                   help="a benchmarks.oracle run of these objects: also report completion over the objects it could "
                        "hold, and mark them in the per-object table")
    p.add_argument("--seed", type=int_in(0, 2**63 - 1), default=0, help="base seed; round r uses SeedSequence([seed, r])")
    p.add_argument("--threads", type=int_in(0, 256), default=0, help="torch threads (0: torch's default; 0 to 256)")
    p.add_argument("--render", metavar="DIR", default=None, help="write one picture per attempt into DIR (created)")
    p.add_argument("--json", default=None, help="also write the summary here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _config(args):
    from datagen.sim.clutter import ClutterConfig
    from datagen.sim.physics import PhysicsConfig

    protocol = f"vgn-{args.scene}" if args.protocol == "vgn" else args.protocol
    return ClutterConfig(protocol=protocol, camera=args.camera, placement=args.placement, seed=args.seed,
                         physics=PhysicsConfig(friction=float(args.friction)), avoid_failed=bool(args.avoid_failed),
                         give_up_after=int(args.give_up_after), give_up_object=int(args.give_up_object),
                         stereo_effects=bool(args.stereo_effects))


def _render(path: Path, img, T_wc: np.ndarray, T_wg, att, end: str | None, gripper) -> None:
    from regnet.io.frame import capture_from_depth
    from regnet.geometry import GraspSet
    from regnet.viz.raster import draw_text
    from regnet.viz.render import render_grasps
    from regnet.viz.raster import write_png

    cap = capture_from_depth(img.depth, img.intrinsics, img.rgb)
    world = cap.points @ T_wc[:3, :3].T + T_wc[:3, 3]
    near = np.abs(world[:, :2]).max(axis=1) < 0.3
    cols = cap.colors[near]
    if T_wg is None:
        g = GraspSet.empty(gripper)
        label = end or ""
    else:
        g = GraspSet.from_poses(np.asarray(T_wg)[None], scores=1.0 if att.success else 0.0, gripper=gripper)
        label = "success" if att.success else f"fail: {att.reason}"
        if att.geometric_good:
            label += " (geometric: good)"
    pic = render_grasps(world[near], cols, g, gripper, width=640, height=480, views=("oblique", "top"))
    draw_text(pic, label, 8, pic.shape[0] - 20, color=(0, 120, 0) if (att is not None and att.success) else (200, 0, 0))
    write_png(path, pic)


def _frame(folder: Path, stem: str, img) -> None:
    """The attempt's depth image (uint16 millimetres, .npy) and colour image (.png), and the camera's
    ``intrinsics.txt`` (fx fy cx cy), each written to a temp file and renamed."""
    from regnet.core.atomic import write_atomic
    from regnet.viz.raster import write_png

    mm = np.clip(np.round(np.asarray(img.depth, np.float64) * 1000.0), 0, 65535).astype(np.uint16)
    write_atomic(folder / f"depth_{stem}.npy", lambda fh: np.save(fh, mm), "--frames")
    write_png(folder / f"color_{stem}.png", np.asarray(img.rgb, np.uint8))
    intr = folder / "intrinsics.txt"
    if not intr.exists():
        write_text_atomic(intr, " ".join(f"{v:.6g}" for v in img.intrinsics) + "\n", "--frames")


def markdown(name: str, s: dict) -> str:
    """The run's figures as a markdown table, then its per-object table."""
    f = ", ".join(f"{k} {v}" for k, v in s["failures"].items() if v)
    sr, cr = s["success_rate_mean_std"], s["completion_rate_mean_std"]
    gv = s["geometric_vs_physical"]
    h = s.get("holdable")
    hc = f"{h['completion_rate']:.1f}" if h else "-"
    table = ("| method | protocol | rounds | attempts | success rate % | completion rate % | completion of holdable % "
             "| per round: SR / CR (mean +- std) | failures | geometric good: held / not held; not good: held "
             "| s / attempt |\n|---|---|---|---|---|---|---|---|---|---|---|\n"
             f"| {name} | {s['protocol']} | {s['rounds']} | {s['attempts']} | {s['success_rate']:.1f} | {s['completion_rate']:.1f} "
             f"| {hc} | {sr[0]:.1f} +- {sr[1]:.1f} / {cr[0]:.1f} +- {cr[1]:.1f} | {f or 'none'} "
             f"| {gv['good_and_held']} / {gv['good_not_held']}; {gv['not_good_but_held']} | {s['seconds_per_attempt_total']:.2f} |")
    rows = ["| object | holdable | placed | removed | attempts | held | top failure |", "|---|---|---|---|---|---|---|"]
    for n, r in s["per_object"].items():
        hold = {True: "yes", False: "no", None: "?"}[r.get("holdable")]
        rows.append(f"| {n} | {hold} | {r['placed']} | {r['removed']} | {r['attempts']} | {r['successes']} "
                    f"| {r['top_failure'] or '-'} |")
    return table + "\n\n" + "\n".join(rows)


def _main(args) -> int:
    from datagen.objects import ObjectError, make_object_set

    cfg, n_rounds, threads = _config(args), args.rounds, args.threads
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    if args.json:
        check_writable(args.json, "--json")
    if args.weights is not None and args.method != "regnet":
        raise InputError(f"--weights is only used by --method regnet (got --method {args.method})")
    for flag, given in (("--hold-model", args.hold_model not in (False, HOLD_MODEL_AUTO)),
                        ("--min-hold", args.min_hold != DEFAULT_MIN_HOLD),
                        ("--max-torque", args.max_torque is not None)):
        if given and args.method != "regnet":
            raise InputError(f"{flag} is only used by --method regnet (got --method {args.method})")
    check_hold_flags(args)
    from regnet.geometry import GripperConfig
    from regnet.geometry.presets import gripper_from_spec

    hand = gripper_from_spec(args.gripper) if args.gripper else None
    if args.any_gripper and args.method != "regnet":
        raise InputError(f"--any-gripper is only used by --method regnet (got --method {args.method})")
    holdable = None
    if args.oracle is not None:
        from .oracle import read_holdable

        holdable = read_holdable(args.oracle, hand or GripperConfig())
    try:
        objects = make_object_set(args.objects, args.scale, args.cache if args.cache else "default")
    except ObjectError as e:
        raise InputError(str(e)) from None
    if holdable is not None:
        missing = sorted(set(objects.names) - set(holdable))
        if missing:
            raise InputError(f"--oracle {args.oracle}: has no verdict on {len(missing)} of these objects, e.g. {missing[0]}")
    run_cfg = {"clutter": cfg.to_dict(), "method": args.method, "weights": args.weights, "objects": args.objects,
               "scale": args.scale}
    if hand is not None:  # the hand's size, body and force: part of what the run measures
        run_cfg["gripper"] = hand.to_dict()
    if args.method == "regnet":  # the hold model and floor that run (none recorded: none ran)
        from regnet.core.defaults import DEFAULT_WEIGHTS
        from regnet.geometry.presets import shipped_weights_for
        from regnet.pipeline.hold import hold_model_for

        shipped = shipped_weights_for(hand)
        if args.weights is None and shipped != DEFAULT_WEIGHTS:  # the hand's own, not the default weights
            run_cfg["shipped_weights"] = shipped.name
        try:  # the weights regnet_method loads (GraspDetector.from_pretrained): for a preset hand, its own if shipped
            hp = hold_model_for(args.weights or shipped, args.hold_model)
        except CheckpointError as e:
            raise InputError(str(e)) from None
        if hp is not None:
            run_cfg["hold_model"] = True if args.hold_model in (True, HOLD_MODEL_AUTO) else args.hold_model
            if args.min_hold:
                run_cfg["min_hold"] = args.min_hold
        if args.max_torque is not None:
            run_cfg["max_torque"] = args.max_torque
    cfg_path, log = out / "config.json", out / "rounds.jsonl"
    old = None
    if cfg_path.exists():  # a damaged folder is one line, not a traceback
        try:
            old = read_json(cfg_path, "--out", what="run configuration")
        except InputError as e:
            raise InputError(f"{e} (a damaged run folder: use another --out)") from None
        if old != json.loads(json.dumps(run_cfg)):
            raise InputError(f"--out {out}: holds a run with other settings ({cfg_path}); use another folder")
    if log.exists() and not log.is_file():
        raise InputError(f"--out {out}: {log.name} is not a file (a damaged run folder: use another --out)")
    if threads:
        import torch

        torch.set_num_threads(threads)
    from datagen.sim.methods import MethodError, make_method
    from datagen.sim.clutter import RoundResult, run_round
    from datagen.sim.stats import summarize

    from regnet.geometry.presets import GripperMismatch

    try:  # before anything is written: a mistyped --method leaves no run folder behind
        method = make_method(args.method, args.weights, cfg.seed, args.hold_model, args.min_hold, hand, args.any_gripper,
                             args.max_torque)
    except GripperMismatch as e:
        raise InputError(f"--gripper {args.gripper}: {e.reason}") from None
    except ValueError as e:
        raise InputError(str(e)) from None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {out}: cannot create it ({e.strerror or e})") from None
    check_writable(cfg_path, "--out")
    if old is None:
        write_text_atomic(cfg_path, json.dumps(run_cfg, indent=1), "--out")
    gripper = hand or getattr(method, "gripper", None) or GripperConfig()
    done: dict[int, RoundResult] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            try:
                r = RoundResult.from_dict(json.loads(line))
            except (ValueError, KeyError, TypeError):
                continue  # a line cut by an interruption: that round runs again
            done[r.index] = r
    todo = [i for i in range(n_rounds) if i not in done]
    render_dir = Path(args.render) if args.render else None
    frames_dir = Path(args.frames) if args.frames else None
    for flag, d in (("--render", render_dir), ("--frames", frames_dir)):
        if d is not None:
            if d.exists() and not d.is_dir():
                raise InputError(f"{flag} {d}: exists and is not a folder")
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise InputError(f"{flag} {d}: cannot create it ({e.strerror or e})") from None
            check_writable(d / "probe.png", flag)  # a read-only folder fails now, not after the first attempt
    from tqdm import tqdm

    bar = tqdm(total=n_rounds, initial=n_rounds - len(todo), disable=args.no_progress, unit="round", file=sys.stderr)
    cache: dict = {}
    with open(log, "a") as fh:
        for i in todo:
            def draw(k, img, T_wc, T_wg, att, end, i=i):
                if frames_dir is not None:
                    _frame(frames_dir, f"{i:04d}_{k:02d}", img)
                if render_dir is not None:
                    _render(render_dir / f"round_{i:04d}_attempt_{k:02d}.png", img, T_wc, T_wg, att, end, gripper)

            hook = draw if render_dir is not None or frames_dir is not None else None
            try:
                r = run_round(i, objects, method, gripper, cfg, hook, cache)
            except MethodError as e:  # the rounds before this one are kept
                raise InputError(f"--method {args.method}: {e}") from None
            except ObjectError as e:
                raise InputError(f"--objects {args.objects}: {e}") from None
            try:
                fh.write(json.dumps(r.to_dict()) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            except OSError as e:  # a full disk: the finished rounds stay, a cut line is run again on resume
                raise InputError(f"--out {out}: cannot write {log.name} ({e.strerror or e})") from None
            done[i] = r
            rr = [done[k] for k in sorted(done) if k < n_rounds]
            s = summarize(rr)
            bar.set_postfix(success=f"{s['success_rate']:.0f}%", completion=f"{s['completion_rate']:.0f}%")
            bar.update(1)
    bar.close()
    rounds = [done[k] for k in range(n_rounds)]
    s = summarize(rounds, holdable)
    s["seconds_per_attempt_total"] = round(sum(r.seconds for r in rounds) / max(1, s["attempts"]), 3)
    s.update(protocol=cfg.protocol, method=args.method, objects=args.objects, camera=cfg.camera, friction=cfg.physics.friction, avoid_failed=cfg.avoid_failed, give_up_after=cfg.give_up_after, give_up_object=cfg.give_up_object,
             seed=cfg.seed)
    text = json.dumps(s, indent=1)
    write_text_atomic(out / "summary.json", text, "--out")
    if args.json:
        write_text_atomic(args.json, text, "--json")
    print(markdown(args.method, s))
    return 0


def main(argv=None) -> int:
    return run(build_parser(), argv, _main)


if __name__ == "__main__":
    sys.exit(main())
