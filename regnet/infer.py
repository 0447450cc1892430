"""``python -m regnet.infer cloud.ply``: grasps for a user's own capture.

Reads a cloud (any format of :mod:`regnet.cloud_io`) or a depth image (uint16
PNG or ``.npy``) with intrinsics and an optional rgb image, runs
:class:`regnet.detector.GraspDetector` (voxel grid, support plane, objects,
crops of the training extent, the network, the view rule, the selection checks
from the camera's viewpoint (``--camera-pose``; ``--no-selection`` for the
network's order), per-object NMS), and returns the grasps **in the input's own
frame**, each with the object it holds:
a table on stdout, and optionally ``--output grasps.json|.npz|.npy``
(17-column GraspNet-API), ``--render grasps.png`` (headless picture),
``--export scene.ply|.glb|.html``.

Every output path is checked before any work; every output is written to a
temporary file and renamed, so an interruption leaves nothing half-written
(SIGTERM is handled like SIGINT, so both unwind through the clean-up).
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
from pathlib import Path

import numpy as np

from .cli import ArgumentParser, check_writable, run, write_atomic, write_text_atomic
from .cloud_io import (InputError, depth_to_cloud, image_size, pixel_colors, read_cloud, read_depth, read_extrinsics,
                       read_image)
from .capture import CaptureConfig
from .detector import DEFAULT_VIEWS, DEFAULT_WEIGHTS, Detections, GraspDetector, keep_objects  # noqa: F401
from .geometry.grasp_set import GraspSet
from .geometry.gripper import GripperConfig
from .precision import PRECISIONS
from .selection import SelectionConfig

_OUTPUT_EXTS = {"--output": (".json", ".npz", ".npy"), "--render": (".png",), "--export": (".ply", ".glb", ".html")}


def grasp_table(gs: GraspSet, top: int) -> str:
    """The best ``top`` grasps as a text table (origin = finger base, input frame)."""
    lines = ["  #  object  score   origin (m)                 approach                  closing axis              width",
             "---  ------  -----  -------------------------  ------------------------  ------------------------  -----"]
    for i in range(min(top, len(gs))):
        p, a, y = gs.origins[i], gs.approach[i], gs.closing_axis[i]
        lines.append(f"{i:3d}  {gs.object_ids[i]:6d}  {gs.scores[i]:.3f}  ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f})  "
                     f"({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})  ({y[0]:+.2f}, {y[1]:+.2f}, {y[2]:+.2f})  {gs.widths[i]:.3f}")
    return "\n".join(lines)


def grasps_json(gs: GraspSet, gripper: GripperConfig, stages: dict) -> dict:
    """The JSON document of ``--output x.json``: grasps grouped by object, best first."""
    from .frame import ros_pose

    objects: dict[str, list] = {}
    position, quaternion = ros_pose(gs.poses)
    for i in range(len(gs)):
        objects.setdefault(str(int(gs.object_ids[i])), []).append(
            {"pose": gs.poses[i].tolist(), "position": position[i].tolist(), "quaternion_xyzw": quaternion[i].tolist(),
             "width": float(gs.widths[i]), "score": float(gs.scores[i])})
    return {"frame": "input (T_input_grasp, origin at the finger base; position + quaternion_xyzw: the same pose "
                     "as a ROS geometry_msgs/Pose)", "objects": objects,
            "num_grasps": len(gs), "gripper": gripper.to_dict(), "stages": stages}


def check_output_path(flag: str, path: str) -> None:
    """Refuses, before any work, an output path with a wrong extension, in a missing or read-only folder,
    or onto a folder."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in _OUTPUT_EXTS[flag]:
        raise InputError(f"{flag} {path}: must end in {', '.join(_OUTPUT_EXTS[flag])}")
    check_writable(path, flag)


def write_output(path: str, gs: GraspSet, gripper: GripperConfig, stages: dict) -> None:
    """``--output``: ``.json`` (grouped by object), ``.npz`` (GraspSet) or ``.npy`` (17-column GraspNet-API),
    written to a temporary file and renamed."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".json":
        write_text_atomic(path, json.dumps(grasps_json(gs, gripper, stages), indent=1), "--output")
    elif ext == ".npz":
        write_atomic(path, gs.save, "--output")
    elif ext == ".npy":
        write_atomic(path, lambda t: np.save(t, gs.to_graspnet_array()), "--output")
    else:
        raise InputError(f"--output must end in .json, .npz or .npy, got {path!r}")


def _number(name: str, cast, ok, what: str):
    """An argparse type: ``cast(text)`` that must satisfy ``ok``, else InputError naming ``name`` (and ``what``)."""
    def parse(text: str):
        try:
            v = cast(text)
        except ValueError:
            raise InputError(f"{name} must be {'an integer' if cast is int else 'a number'}, got {text!r}") from None
        if not ok(v):
            raise InputError(f"{name} must be {what}, got {text}")
        return v
    return parse


def _positive(name: str):
    return _number(name, float, lambda v: math.isfinite(v) and v > 0, "a positive finite number")


def _positive_int(name: str):
    return _number(name, int, lambda v: v >= 1, ">= 1")


_unit_interval = _number("--score-threshold", float, lambda v: 0.0 <= v < 1.0, "in [0, 1)")
_seed = _number("--seed", int, lambda v: 0 <= v < 2**63, "in [0, 2**63)")


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="python -m regnet.infer", description="6-DoF grasps for a point cloud or depth image (REGNet).")
    p.add_argument("cloud", nargs="?", help=".ply/.pcd/.xyz/.npy/.npz point cloud (metres, or see --scale)")
    p.add_argument("--depth", help="depth image instead of a cloud: uint16 PNG or .npy (with --intrinsics)")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"), help="pinhole, pixels")
    p.add_argument("--depth-scale", type=_positive("--depth-scale"), default=1000.0,
                   help="depth units per metre (default 1000: millimetres)")
    p.add_argument("--rgb", help="colour image matching --depth (PNG/JPEG or .npy)")
    p.add_argument("--segmentation", help="instance image matching --depth (PNG/.npy, 0 = background): objects "
                                          "are these instances")
    p.add_argument("--mask", help="image matching --depth: only pixels with a non-zero value are used")
    p.add_argument("--object", type=int, nargs="+", metavar="ID", help="only grasps on these object ids")
    p.add_argument("--pixel", type=int, nargs=2, metavar=("U", "V"), help="only grasps on the object at this pixel")
    p.add_argument("--box", type=int, nargs=4, metavar=("U0", "V0", "U1", "V1"),
                   help="only grasps on the objects whose points lie mostly in this pixel box")
    p.add_argument("--scale", type=_positive("--scale"), default=1.0, help="factor to metres for the cloud (0.001 for mm)")
    p.add_argument("--extrinsics", help="4x4 camera-to-world text file (world: z up, table at z = 0)")
    p.add_argument("--camera-pose", help="4x4 pose of the camera in the cloud's frame, text file (default: the "
                                         "cloud is in the camera's frame, as --depth gives it)")
    p.add_argument("--no-selection", action="store_true",
                   help="the network's order and score: no ranking by the antipodal score of the observed contacts, "
                        "no demotion of grasps whose hand reaches into space the camera did not see or whose "
                        "observed contacts are not antipodal (regnet.selection)")
    p.add_argument("--no-table", action="store_true",
                   help="the cloud is one segmented object without a table (its frame z up, or --extrinsics)")
    p.add_argument("--workspace-height", type=_positive("--workspace-height"), default=0.35,
                   help="keep points up to this height above the table, metres (default 0.35)")
    p.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    p.add_argument("--gripper", help="GripperConfig JSON; warns when it differs from the checkpoint's")
    p.add_argument("--device", default="cpu", help="torch device of the network: cpu, cuda, cuda:N (default cpu)")
    p.add_argument("--top-k", type=_positive_int("--top-k"), default=1000, help="grasps per crop before the view rule")
    p.add_argument("--per-object", type=int, default=0, help="grasps kept per object after NMS (0 = all)")
    p.add_argument("--views", type=_positive_int("--views"), default=DEFAULT_VIEWS,
                   help="network passes per crop, each with the crop turned about the table normal "
                        f"(default {DEFAULT_VIEWS}; more: more distinct grasps, slower)")
    p.add_argument("--score-threshold", type=_unit_interval, default=0.5,
                   help="keep the network's grasps whose P(y=1) exceeds this, in [0, 1) (default 0.5; before the "
                        "selection re-scores them)")
    p.add_argument("--nms", dest="nms", action="store_true", default=True, help="per-object NMS (default)")
    p.add_argument("--no-nms", dest="nms", action="store_false", help="skip non-maximum suppression")
    p.add_argument("--output", help="grasps.json | grasps.npz | grasps.npy (17-column GraspNet-API)")
    p.add_argument("--render", help="write a PNG picture of the cloud and grippers")
    p.add_argument("--render-views", nargs="+", choices=("oblique", "top", "side"), default=["oblique"],
                   help="the --render picture's views, tiled left to right (default oblique)")
    p.add_argument("--export", help="write the cloud with gripper meshes (.ply, .glb or interactive .html)")
    p.add_argument("--precision", choices=PRECISIONS, default="auto",
                   help="the network's precision: auto (default: bf16 only where the CPU or GPU runs it natively, "
                        "else fp32; the choice and why are in the stages), fp32 or bf16")
    p.add_argument("--bag", help="a ROS 1 .bag or ROS 2 bag (folder, .db3, .mcap) instead of a cloud or --depth: every "
                                 "selected frame is run (regnet.bag; pip install \"regnet[bag]\")")
    p.add_argument("--topic", nargs="+", metavar="TOPIC",
                   help="the bag's topics: a depth Image and its CameraInfo (and a colour Image), or a PointCloud2")
    p.add_argument("--every", type=_positive_int("--every"), default=1, help="with --bag: every N-th frame (default 1)")
    p.add_argument("--stamp", help="with --bag: only the frame with this header stamp (seconds, or nanoseconds)")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--show", type=int, default=10, help="grasps listed on stdout")
    p.add_argument("--verbose", action="store_true", help="what each stage kept, timings; tracebacks on errors")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return p


def _image_for_depth(path: str, what: str, shape: tuple[int, int]) -> np.ndarray:
    a = read_image(path, what)
    if a.shape[:2] != tuple(shape):
        raise InputError(f"{what} {path}: size {a.shape[1]} x {a.shape[0]} differs from the depth image's "
                         f"{shape[1]} x {shape[0]}")
    return a if a.ndim == 2 else a[:, :, 0]


def load_input(args, need_colors: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None,
                                                         np.ndarray | None, tuple | None]:
    """``(points, colors, instance ids per point, flat pixel index per point, depth shape)`` of the CLI's input.
    ``need_colors=False`` (a geometry-only model and no picture to draw) checks ``--rgb``'s size and skips
    decoding it."""
    if (args.cloud is None) == (args.depth is None):
        raise InputError("give either a cloud file or --depth with --intrinsics")
    if args.depth is None:
        for flag in ("rgb", "segmentation", "mask", "pixel", "box"):
            if getattr(args, flag) is not None:
                raise InputError(f"--{flag} needs --depth (it refers to the depth image's pixels)")
        pts, cols = read_cloud(args.cloud, args.scale)
        return pts, cols, None, None, None
    if not args.intrinsics:
        raise InputError("--depth needs --intrinsics FX FY CX CY")
    depth = read_depth(args.depth, args.depth_scale)
    if args.mask:
        depth = np.where(_image_for_depth(args.mask, "--mask", depth.shape) != 0, depth, 0.0)
        if not (depth > 0).any():
            raise InputError(f"--mask {args.mask}: no masked pixel has a depth reading")
    pts, flat = depth_to_cloud(depth, tuple(args.intrinsics))
    cols = None
    if args.rgb:
        size = image_size(args.rgb, "--rgb")
        if size is not None and size != depth.shape:
            raise InputError(f"--rgb {args.rgb}: size {size[1]} x {size[0]} differs from the depth image's "
                             f"{depth.shape[1]} x {depth.shape[0]}")
        if need_colors or size is None:  # decoding a 1280 x 720 PNG (open3d's import) costs ~0.5 s
            cols = pixel_colors(read_image(args.rgb, "--rgb"), depth.shape, args.rgb)[flat]
    inst = None
    if args.segmentation:
        seg = _image_for_depth(args.segmentation, "--segmentation", depth.shape)
        if seg.dtype.kind not in "ui":
            raise InputError(f"--segmentation {args.segmentation}: instance ids must be integers, got {seg.dtype}")
        inst = seg.reshape(-1)[flat].astype(np.int64)
    return pts, cols, inst, flat, depth.shape


def _selected_objects(args, det: Detections, flat: np.ndarray | None, shape) -> list[int] | None:
    """The object ids chosen by ``--object``, ``--pixel`` or ``--box`` (None: all)."""
    if args.object:
        return list(args.object)
    if args.pixel is None and args.box is None:
        return None
    H, W = shape
    if args.pixel is not None:
        u, v = args.pixel
        if not (0 <= u < W and 0 <= v < H):
            raise InputError(f"--pixel {u} {v}: outside the {W} x {H} image")
        u0, v0, u1, v1 = u - 3, v - 3, u + 4, v + 4
    else:
        u0, v0, u1, v1 = args.box
        if not (0 <= u0 < u1 <= W and 0 <= v0 < v1 <= H):
            raise InputError(f"--box {u0} {v0} {u1} {v1}: not a box inside the {W} x {H} image (u0 < u1, v0 < v1)")
    v, u = np.divmod(flat, W)
    inside = (u >= u0) & (u < u1) & (v >= v0) & (v < v1)
    labels = det.capture.point_labels[inside]
    ids = [int(k) for k in np.unique(labels) if k > 0]
    if not ids:
        raise InputError("no object under --pixel/--box (only table, wall or background points there)")
    if args.pixel is not None:  # the object most of the pixel's neighbourhood belongs to
        vals, counts = np.unique(labels[labels > 0], return_counts=True)
        ids = [int(vals[counts.argmax()])]
    return ids


def _detector(args) -> GraspDetector:
    """The detector of the command line's flags."""
    return GraspDetector.from_pretrained(args.weights, device=args.device, per_object=args.per_object,
                                         views=args.views, capture=CaptureConfig(workspace_height=args.workspace_height),
                                         selection=None if args.no_selection else SelectionConfig(),
                                         precision=args.precision)


def _body(args, p: ArgumentParser) -> int:
    if args.bag:
        from .bag import infer_bag

        return infer_bag(args, lambda: _detector(args))
    for flag, given in (("--topic", args.topic), ("--stamp", args.stamp)):
        if given is not None:
            raise InputError(f"{flag} needs --bag")
    for flag in ("--output", "--render", "--export"):
        path = getattr(args, flag[2:])
        if path:
            check_output_path(flag, path)
    if args.per_object < 0:
        raise InputError(f"--per-object must be >= 0, got {args.per_object}")
    T = read_extrinsics(args.extrinsics) if args.extrinsics else None
    T_cam = read_extrinsics(args.camera_pose, "--camera-pose") if args.camera_pose else None
    if T_cam is not None and args.depth:
        raise InputError("--camera-pose is for cloud files: --depth's cloud is in the camera's frame")
    det = _detector(args)
    need_colors = det.model.config.use_rgb or bool(args.render or args.export)
    pts, cols, inst, flat, shape = load_input(args, need_colors)
    if args.gripper:
        try:
            g = GripperConfig.from_dict(json.loads(Path(args.gripper).read_text()))
        except (OSError, ValueError) as e:
            raise InputError(f"--gripper {args.gripper}: {e}") from None
        if g != det.model.gripper and not args.quiet:
            print(f"warning: --gripper differs from the checkpoint's gripper {det.model.gripper.to_dict()}; "
                  "collision checks use yours", file=sys.stderr)
        det.gripper = g
    res = det(pts, cols, T_world_input=T, score_threshold=args.score_threshold, top_k=args.top_k, nms=args.nms,
              seed=args.seed, no_table=args.no_table, instance=inst, T_input_camera=T_cam)
    objects = _selected_objects(args, res, flat, shape)
    if objects is not None:
        res = res._replace(grasps=keep_objects(res.grasps, objects, res.capture.num_objects, "--object"))
    gs, st = res.grasps, res.stages
    if args.output:
        write_output(args.output, gs, det.gripper, st)
    if args.render or args.export:
        from .render import export_scene, render_grasps, write_png

        up = res.T_world_input[2, :3]  # the table normal in the input frame
        if args.render:
            write_png(args.render, render_grasps(pts, cols, gs, det.gripper, up=up, views=tuple(args.render_views)))
        if args.export:
            export_scene(args.export, pts, cols, gs, det.gripper, up=up)
    if not args.quiet:
        n_obj = len(set(gs.object_ids.tolist()))
        print(f"{len(gs)} grasps on {n_obj} of {res.capture.num_objects} objects (input frame), best first")
        print(grasp_table(gs, args.show))
        if not len(gs) and "reason" in st:
            print(f"no grasps: {st['reason']}", file=sys.stderr)
        if "skipped" in st.get("selection", "") and not args.no_table:
            print(f"warning: {st['selection']}", file=sys.stderr)
        if args.verbose:
            print(json.dumps(st))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    # SIGTERM like SIGINT: unwinds through the writers' clean-up (no temp file left behind)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    return run(p, argv, lambda args: _body(args, p))


if __name__ == "__main__":
    raise SystemExit(main())
