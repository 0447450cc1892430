"""``python -m regnet.infer cloud.ply``: grasps for a user's own capture.

Reads a cloud (any format of :mod:`regnet.io.clouds`) or a depth image (uint16
PNG or ``.npy``) with intrinsics and an optional rgb image, runs
:class:`regnet.pipeline.detector.GraspDetector` (voxel grid, support plane, objects,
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
import os
import sys

from .cli import (ArgumentParser, add_config_flags, add_gripper_flags, add_hold_flags, check_hold_flags,
                  config_from_flags, int_in, number_in, run)
from .core.atomic import check_writable, write_atomic, write_text_atomic
from .core.inputs import InputError, input_file
from .io.grasps import grasps_json
from .pipeline.config import MAX_TOP_K, DetectorConfig

# numpy, torch and the detector are imported when the arguments and the input files have passed their checks
# (check_args): `regnet-infer --help` and a wrong command answer without them (~0.1 s instead of ~3 s).
MAX_OBJECT_ID = 1_000_000
"""Upper bound of an ``--object`` id (ids are 1..K, K the objects found)."""
MAX_PIXEL = 100_000
"""Upper bound of a ``--pixel`` / ``--box`` coordinate (the image's size is checked when it is known)."""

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


def check_output_path(flag: str, path: str) -> None:
    """Refuses, before any work, an output path with a wrong extension, in a missing or read-only folder,
    or onto a folder."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in _OUTPUT_EXTS[flag]:
        raise InputError(f"{flag} {path}: must end in {', '.join(_OUTPUT_EXTS[flag])}")
    check_writable(path, flag)


def write_output(path: str, gs: GraspSet, gripper: GripperConfig, stages: dict, rank_keys=None,
                 hold_probabilities=None) -> None:
    """``--output``: ``.json`` (grouped by object, with ``rank_keys`` and hold probabilities where given), ``.npz`` (GraspSet) or
    ``.npy`` (17-column GraspNet-API; both with the scores P(y=1), best first), written to a temporary file and
    renamed."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".json":
        write_text_atomic(path, json.dumps(grasps_json(gs, gripper, stages, rank_keys, hold_probabilities), indent=1), "--output")
    elif ext == ".npz":
        write_atomic(path, gs.save, "--output")
    elif ext == ".npy":
        import numpy as np

        write_atomic(path, lambda t: np.save(t, gs.to_graspnet_array()), "--output")
    else:
        raise InputError(f"--output must end in .json, .npz or .npy, got {path!r}")


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="python -m regnet.infer", description="6-DoF grasps for a point cloud or depth image (REGNet).")
    p.add_argument("cloud", nargs="?", help=".ply/.pcd/.xyz/.npy/.npz point cloud (metres, or see --scale)")
    p.add_argument("--example", action="store_true",
                   help="run on the shipped example capture (regnet/examples/tabletop.ply: a generated tabletop, 24k points)")
    p.add_argument("--depth", help="depth image instead of a cloud: 16-bit PNG or .npy (with --intrinsics); an 8-bit "
                                   "PNG is refused (it holds no depth)")
    p.add_argument("--intrinsics", nargs=4, type=number_in(-1e6, 1e6), metavar=("FX", "FY", "CX", "CY"),
                   help="pinhole, pixels (--depth only)")
    p.add_argument("--depth-scale", type=number_in(1e-3, 1e6),
                   help="depth units per metre, 0.001 to 1e6 (default 1000: millimetres; --depth only)")
    p.add_argument("--rgb", help="colour image matching --depth (PNG/JPEG or .npy)")
    p.add_argument("--segmentation", help="instance image matching --depth (PNG/.npy, 0 = background): objects "
                                          "are these instances")
    p.add_argument("--mask", help="image matching --depth (PNG/.npy, bool or numbers): only pixels with a non-zero "
                                  "value are used")
    p.add_argument("--object", type=int_in(1, MAX_OBJECT_ID), nargs="+", metavar="ID",
                   help=f"only grasps on these object ids (1 to {MAX_OBJECT_ID:,})")
    p.add_argument("--pixel", type=int_in(0, MAX_PIXEL), nargs=2, metavar=("U", "V"),
                   help="only grasps on the object at this pixel (inside the --depth image)")
    p.add_argument("--box", type=int_in(0, MAX_PIXEL), nargs=4, metavar=("U0", "V0", "U1", "V1"),
                   help="only grasps on the objects whose points lie mostly in this pixel box (u0 < u1, v0 < v1, "
                        "inside the --depth image)")
    p.add_argument("--scale", type=number_in(1e-6, 1e3),
                   help="factor to metres for the cloud file, 1e-6 to 1000 (0.001 for mm; default 1)")
    p.add_argument("--extrinsics", help="4x4 camera-to-world text file (world: z up, table at z = 0)")
    p.add_argument("--camera-pose", help="4x4 pose of the camera in the cloud's frame, text file (default: the "
                                         "cloud is in the camera's frame, as --depth gives it; cloud files only)")
    add_hold_flags(p, min_hold=False)
    p.add_argument("--no-table", action="store_true",
                   help="the cloud is one segmented object without a table (its frame z up, or --extrinsics)")
    p.add_argument("--weights", help="checkpoint (default: the shipped weights; with --gripper panda the Panda's own)")
    add_gripper_flags(p)
    p.add_argument("--device", default="cpu", help="torch device of the network: cpu, cuda, cuda:N (default cpu)")
    p.add_argument("--output", help="grasps.json | grasps.npz | grasps.npy (17-column GraspNet-API)")
    p.add_argument("--render", help="write a PNG picture of the cloud and grippers")
    p.add_argument("--render-views", nargs="+", choices=("oblique", "top", "side"),
                   help="the --render picture's views, tiled left to right (default oblique; with --render only)")
    p.add_argument("--export", help="write the cloud with gripper meshes (.ply, .glb or interactive .html)")
    p.add_argument("--bag", help="a ROS 1 .bag or ROS 2 bag (folder, .db3, .mcap) instead of a cloud or --depth: every "
                                 "selected frame is run (regnet.io.bag; pip install \"regnet[bag]\")")
    p.add_argument("--topic", nargs="+", metavar="TOPIC",
                   help="the bag's topics: a depth Image and its CameraInfo (and a colour Image), or a PointCloud2")
    p.add_argument("--every", type=int_in(1, MAX_TOP_K), default=None,
                   help="with --bag: every N-th frame (1 to 100,000; default 1)")
    p.add_argument("--stamp", help="with --bag: only the frame with this header stamp (seconds, or nanoseconds)")
    p.add_argument("--show", type=int_in(0, MAX_TOP_K), default=10, help="grasps listed on stdout (0 to 100,000)")
    add_config_flags(p.add_argument_group("detector settings (regnet.pipeline.config.DetectorConfig)"), DetectorConfig)  # the detector's settings: one flag per DetectorConfig field
    p.add_argument("--verbose", action="store_true", help="what each stage kept, timings; tracebacks on errors")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return p


_DEPTH_ONLY = ("rgb", "segmentation", "mask", "pixel", "box", "intrinsics", "depth_scale")
_INPUT_FILES = ("depth", "rgb", "segmentation", "mask", "extrinsics", "camera_pose", "weights")


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_args(args) -> dict | None:
    """Every check of the command line that needs neither numpy's decoding nor torch, before any work:
    one input mode (a cloud file, or ``--depth`` with ``--intrinsics``) and no flag that means nothing in it;
    ``--box`` ordered; each output path writable with its extension; each input file a readable regular file
    (:func:`regnet.core.inputs.input_file`: no FIFO, device or folder); ``--pixel`` / ``--box`` inside the depth
    image where its header tells its size; ``--device`` spelled right. Fills in the defaults of ``--scale``
    and ``--depth-scale``; returns the ``--gripper`` hand (None without one). Raises :class:`InputError`."""
    if args.example:
        if args.cloud is not None or args.depth is not None:
            raise InputError("--example is the input: give no cloud file, --depth or --bag with it")
        from .core.defaults import EXAMPLE_CLOUD

        args.cloud = str(EXAMPLE_CLOUD)
    if (args.cloud is None) == (args.depth is None):
        raise InputError("give either a cloud file or --depth with --intrinsics" if args.cloud is None else
                         f"give either the cloud file {args.cloud} or --depth {args.depth}, not both")
    if args.depth is None:
        for dest in _DEPTH_ONLY:
            if getattr(args, dest) is not None:
                raise InputError(f"{_flag(dest)} needs --depth (it refers to the depth image; the cloud file "
                                 "needs none)")
    else:
        if not args.intrinsics:
            raise InputError("--depth needs --intrinsics FX FY CX CY")
        fx, fy = args.intrinsics[:2]
        if fx <= 0 or fy <= 0:
            raise InputError(f"--intrinsics: fx and fy must be positive, got {fx:g} {fy:g}")
        if args.scale is not None:
            raise InputError("--scale is for cloud files; a --depth image's units are set by --depth-scale")
        if args.camera_pose is not None:
            raise InputError("--camera-pose is for cloud files: --depth's cloud is in the camera's frame")
        if args.object and (args.pixel or args.box):
            raise InputError("--object and --pixel / --box both choose objects: give one of them")
        if args.pixel and args.box:
            raise InputError("--pixel and --box both choose objects: give one of them")
    if args.render_views is not None and not args.render:
        raise InputError("--render-views needs --render (it chooses the views of the --render picture)")
    args.render_views = args.render_views or ["oblique"]
    args.scale = 1.0 if args.scale is None else args.scale
    args.depth_scale = 1000.0 if args.depth_scale is None else args.depth_scale
    if args.box is not None:
        u0, v0, u1, v1 = args.box
        if not (u0 < u1 and v0 < v1):
            raise InputError(f"--box {u0} {v0} {u1} {v1}: needs u0 < u1 and v0 < v1")
    dev = args.device
    if not (dev == "cpu" or dev == "cuda" or (dev.startswith("cuda:") and dev[5:].isdigit())):
        raise InputError(f"--device {dev}: must be cpu, cuda or cuda:N")
    for flag in ("--output", "--render", "--export"):
        path = getattr(args, flag[2:])
        if path:
            check_output_path(flag, path)
    if args.cloud is not None:
        input_file(args.cloud)
    for dest in _INPUT_FILES:
        if getattr(args, dest) is not None:
            input_file(getattr(args, dest), _flag(dest))
    check_hold_flags(args)
    if args.depth is not None and (args.pixel or args.box):
        from .io.images import image_size

        size = image_size(args.depth, "--depth")
        if size is not None:
            _check_pixels(args, size)
    if not args.gripper:
        return None
    from .geometry.presets import gripper_from_spec  # numpy

    return gripper_from_spec(args.gripper)


def _check_pixels(args, shape: tuple[int, int]) -> None:
    """``--pixel`` / ``--box`` inside an image of ``shape`` (height, width)."""
    H, W = shape
    if args.pixel is not None:
        u, v = args.pixel
        if not (u < W and v < H):
            raise InputError(f"--pixel {u} {v}: outside the {W} x {H} depth image (0 <= u < {W}, 0 <= v < {H})")
    if args.box is not None:
        u0, v0, u1, v1 = args.box
        if not (u1 <= W and v1 <= H):
            raise InputError(f"--box {u0} {v0} {u1} {v1}: not inside the {W} x {H} depth image (u1 <= {W}, "
                             f"v1 <= {H})")


def load_input(args, need_colors: bool = True) -> tuple:
    """``(points, colors, instance ids per point, flat pixel index per point, depth shape)`` of the CLI's input
    (after :func:`check_args`; a depth image through :func:`regnet.io.frame.read_capture`).
    ``need_colors=False`` (a geometry-only model and no picture to draw) checks ``--rgb``'s size and skips
    decoding it."""
    from .io.clouds import check_cloud_extent, read_cloud

    if args.depth is None:
        pts, cols = read_cloud(args.cloud, args.scale)
        check_cloud_extent(pts, args.cloud, "--scale 0.001")
        return pts, cols, None, None, None
    from .io.frame import read_capture

    cap = read_capture(args.depth, tuple(args.intrinsics), args.depth_scale, args.rgb, args.mask,
                       args.segmentation, decode_rgb=need_colors)
    _check_pixels(args, cap.image_shape)
    check_cloud_extent(cap.points, f"--depth {args.depth}", f"--depth-scale (now {args.depth_scale:g} units per metre)")
    return cap.points, cap.colors, cap.instance, cap.pixels, cap.image_shape


def rgb_colors(path: str, shape: tuple[int, int], flat):
    """``--rgb``'s colours in [0, 1] of the depth pixels ``flat`` (an image of the depth image's ``shape``)."""
    from .io.images import pixel_colors, read_image

    return pixel_colors(read_image(path, "--rgb"), shape, f"--rgb {path}", flat)


def _selected_objects(args, det, flat, shape) -> list[int] | None:
    """The object ids chosen by ``--object``, ``--pixel`` or ``--box`` (None: all); the pixels were checked
    against the image by :func:`load_input`."""
    import numpy as np

    if args.object:
        return list(args.object)
    if args.pixel is None and args.box is None:
        return None
    H, W = shape
    if args.pixel is not None:
        u, v = args.pixel
        u0, v0, u1, v1 = u - 3, v - 3, u + 4, v + 4
    else:
        u0, v0, u1, v1 = args.box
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


def _detector(args, gripper=None) -> "GraspDetector":
    """The detector of the command line's flags, its proposals checked with ``gripper`` (None: the weights'
    hand); torch is imported here, after every check."""
    from .geometry.presets import GripperMismatch
    from .pipeline.detector import GraspDetector

    try:
        return GraspDetector.from_pretrained(args.weights, device=args.device, gripper=gripper,
                                             any_gripper=args.any_gripper, config=config_from_flags(DetectorConfig, args),
                                             hold=args.hold_model)
    except GripperMismatch as e:  # the hand is too far from the weights'
        raise InputError(f"--gripper {args.gripper}: {e.reason}") from None


def _body(args, p: ArgumentParser) -> int:
    if args.bag and args.example:
        raise InputError("--example is the input: give no cloud file, --depth or --bag with it")
    if args.bag:
        check_hold_flags(args)
        from .geometry.presets import gripper_from_spec

        gripper = gripper_from_spec(args.gripper) if args.gripper else None
        args.every = 1 if args.every is None else args.every
        return infer_bag(args, lambda: _detector(args, gripper))
    for flag, given in (("--topic", args.topic), ("--stamp", args.stamp), ("--every", args.every)):
        if given is not None:
            raise InputError(f"{flag} needs --bag")
    gripper = check_args(args)  # everything known without numpy's decoding or torch, before any import
    from .io.poses import read_extrinsics

    T = read_extrinsics(args.extrinsics) if args.extrinsics else None
    T_cam = read_extrinsics(args.camera_pose, "--camera-pose") if args.camera_pose else None
    # the input before the network: a bad file is refused without the ~1 s load (--rgb is decoded below
    # only where the model or a picture needs its colours)
    pts, cols, inst, flat, shape = load_input(args, need_colors=bool(args.render or args.export))
    det = _detector(args, gripper)
    if det.model.config.use_rgb and args.rgb and cols is None:
        cols = rgb_colors(args.rgb, shape, flat)
    res = det(pts, cols, T_world_input=T, no_table=args.no_table, instance=inst, T_input_camera=T_cam)
    objects = _selected_objects(args, res, flat, shape)
    if objects is not None:
        res = res.on_objects(objects, "--object")
    gs, st = res.grasps, res.stages
    if args.output:
        write_output(args.output, gs, det.gripper, st, res.rank_keys, res.hold_probabilities)
    if args.render or args.export:
        from .viz.raster import write_png
        from .viz.render import export_scene, render_grasps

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


def infer_bag(args, make_detector) -> int:
    """``regnet-infer --bag FILE --topic ...``: the detector (``make_detector()``, built from the same flags
    as for one capture) on every selected frame; one line per frame on stdout and, with ``--output
    FOLDER``, one ``regnet-infer --output`` JSON per frame, ``FOLDER/<index>_<stamp ns>.json`` (with the
    frame's topic, index, stamp and frame id under ``"bag"``)."""
    import json
    from pathlib import Path

    from .io.bag import parse_stamp, read_frames
    from .io.clouds import check_cloud_extent

    for flag in ("cloud", "depth", "rgb", "segmentation", "mask", "pixel", "box", "render", "export", "camera_pose",
                 "intrinsics", "object"):
        if getattr(args, flag, None) is not None:
            raise InputError(f"--{flag.replace('_', '-')} does not go with --bag (the bag holds the captures)")
    if os.path.exists(args.bag) and not os.path.isdir(args.bag):
        input_file(args.bag, "--bag", what="bag")  # no FIFO, device or unreadable file (a ROS 2 bag may be a folder)
    out = None
    if args.output:
        out = Path(args.output)
        if out.exists() and not out.is_dir():
            raise InputError(f"--output {out}: with --bag, --output names a folder (one JSON per frame)")
        if out.suffix.lower() in (".json", ".npz", ".npy"):
            raise InputError(f"--output {out}: with --bag, --output names a folder (one JSON per frame), not a {out.suffix} file")
        if not out.parent.is_dir():
            raise InputError(f"--output {out}: the folder {out.parent} does not exist")
        if out.is_dir():
            check_writable(out / "probe.json", "--output")
        else:  # made at the first frame's answer: a refused run leaves no empty folder
            check_writable(out, "--output")
    stamp = parse_stamp(args.stamp) if args.stamp is not None else None
    det = make_detector()
    from .io.poses import read_extrinsics

    T = read_extrinsics(args.extrinsics) if args.extrinsics else None
    n = 0
    given = args.depth_scale  # None: 16UC1 in millimetres, 32FC1 in metres (REP 118)
    depth_scale, float_scale = (1000.0, 1.0) if given is None else (given, given)
    for fr in read_frames(args.bag, args.topic or [], args.every, stamp, depth_scale, float_scale):
        check_cloud_extent(fr.capture.points, f"--bag {args.bag} frame {fr.index} ({fr.topic}, {fr.encoding})",
                           bag_units_hint(fr.encoding, depth_scale, float_scale))
        res = det(fr.capture.points, fr.capture.colors, T_world_input=T, no_table=args.no_table)
        gs, st = res.grasps, dict(res.stages)
        doc = grasps_json(gs, det.gripper, st, res.rank_keys, res.hold_probabilities)
        doc["bag"] = {"file": str(args.bag), "topic": fr.topic, "index": fr.index, "stamp_ns": fr.stamp_ns,
                      "frame_id": fr.frame_id}
        if out is not None:
            try:
                out.mkdir(exist_ok=True)
            except OSError as e:
                raise InputError(f"--output {out}: cannot make the folder ({e.strerror or e})") from None
            write_text_atomic(out / f"{fr.index:06d}_{fr.stamp_ns}.json", json.dumps(doc, indent=1), "--output")
        if not args.quiet:
            print(f"frame {fr.index} ({fr.topic}, stamp {fr.stamp_ns}): {len(gs)} grasps on "
                  f"{len(set(gs.object_ids.tolist()))} of {res.capture.num_objects} objects", flush=True)
        n += 1
    if not args.quiet:
        print(f"{n} frames of {args.bag}" + (f"; results in {out}" if out is not None else ""))
    return 0


def bag_units_hint(encoding: str, depth_scale: float, float_scale: float) -> str:
    """What to check when a bag frame's cloud spans more than metres would (its units)."""
    if encoding == "PointCloud2":
        return "the PointCloud2's x, y, z fields, which are read as metres"
    if encoding in ("32FC1", "64FC1"):
        if float_scale == 1.0:
            return (f"the {encoding} image, read as metres (REP 118): if it is in millimetres, pass --depth-scale 1000")
        return f"--depth-scale (now {float_scale:g} units per metre for this {encoding} image)"
    return f"--depth-scale (now {depth_scale:g} units per metre for this {encoding} image)"


def main(argv: list[str] | None = None) -> int:
    """``python -m regnet.infer``: 0, or 2 with one line on stderr for bad input (SIGINT 130, SIGTERM 143,
    both unwinding through the writers' clean-up: no temp file left behind)."""
    p = build_parser()
    return run(p, argv, lambda args: _body(args, p))


if __name__ == "__main__":
    raise SystemExit(main())
