"""``python -m regnet.infer cloud.ply``: grasps for a user's own point cloud.

Reads the cloud (any format of :mod:`regnet.cloud_io`, or a depth image with
intrinsics), brings it into the network's gravity-aligned frame (given
extrinsics, or a RANSAC table plane), crops the workspace above the table,
removes outliers, runs the detector, checks every grasp against the observed
cloud, and returns the grasps **in the input's own frame**: a table on stdout,
and optionally ``--output grasps.json|.npz|.npy`` (17-column GraspNet-API),
``--render grasps.png`` (headless picture), ``--export scene.ply|.glb``.

Python API: ``GraspDetector.from_pretrained()(points, colors) -> GraspSet``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import torch

from .checkpoint import CheckpointError, load_checkpoint
from .cloud_io import InputError, check_cloud, cloud_from_depth, read_cloud, read_extrinsics, table_frame
from .geometry.frames import invert_pose
from .geometry.grasp_set import GraspSet
from .geometry.gripper import GripperConfig
from .model.network import RegNet
from .postprocess import postprocess

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "regnet_small.pt"
"""The shipped weights, loaded when no path is given."""


class GraspDetector:
    """Detector for raw clouds: frame handling, workspace crop, the network and post-processing."""

    def __init__(self, model: RegNet, gripper: GripperConfig | None = None, workspace_height: float = 0.35,
                 workspace_radius: float = 0.5, remove_outliers: bool = True):
        self.model = model.eval()
        self.gripper = gripper or model.gripper
        self.workspace_height, self.workspace_radius = workspace_height, workspace_radius
        self.remove_outliers = remove_outliers
        self.last_stages: dict[str, object] = {}
        self.last_T_world_input = np.eye(4)

    @classmethod
    def from_pretrained(cls, path: str | os.PathLike | None = None, **kw) -> "GraspDetector":
        """Loads ``path`` (default: the shipped weights). Raises CheckpointError if missing or corrupted."""
        p = Path(path) if path is not None else DEFAULT_WEIGHTS
        if path is None and not p.exists():
            raise CheckpointError(f"no shipped weights at {p}: this build has none yet; train with "
                                  "`python -m regnet.train` and pass --weights RUN/last.pt")
        model, _ = load_checkpoint(p)
        return cls(model, **kw)

    def __call__(self, points: np.ndarray, colors: np.ndarray | None = None, T_world_input: np.ndarray | None = None,
                 score_threshold: float = 0.5, top_k: int = 1000, nms: bool = True, seed: int = 0,
                 bf16: bool = False) -> GraspSet:
        t0 = time.perf_counter()
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"points must have shape (N, 3), got {pts.shape}")
        finite = check_cloud(pts)
        pts = pts[finite]
        col = None if colors is None else np.asarray(colors, dtype=np.float64)[finite]
        st: dict[str, object] = {"input_points": int(len(points)), "finite_points": int(len(pts))}
        T = table_frame(pts, seed) if T_world_input is None else np.asarray(T_world_input, float)
        st["frame"] = "given extrinsics" if T_world_input is not None else "RANSAC table plane"
        pw = pts @ T[:3, :3].T + T[:3, 3]
        keep = (pw[:, 2] > -0.01) & (pw[:, 2] < self.workspace_height)
        if keep.any():  # and within the radius of the workspace's middle
            keep &= np.linalg.norm(pw[:, :2] - np.median(pw[keep, :2], axis=0), axis=1) < self.workspace_radius
        pw = pw[keep]
        col = None if col is None else col[keep]
        if self.remove_outliers and len(pw) > 100:
            from ._open3d import import_open3d

            o3d = import_open3d()
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pw))
            _, ok = pc.remove_statistical_outlier(nb_neighbors=16, std_ratio=3.0)
            pw = pw[ok]
            col = None if col is None else col[ok]
        st["points_after_crop"] = int(len(pw))
        if len(pw) < 200:
            raise InputError(f"only {len(pw)} points remain in the workspace above the table (need >= 200); "
                             "check the frame (--extrinsics) or the --workspace size")
        if self.model.config.use_rgb and col is None:
            col = np.full_like(pw, 0.5)
            st["colors"] = "none given: neutral grey used"
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else torch.autocast("cpu", enabled=False)
        with ctx:
            gs = self.model.detect(pw, col, seed=seed, score_threshold=score_threshold)
        ms = dict(self.model.last_stages)
        ms["network_points"] = ms.pop("input_points", None)
        st.update(ms)
        before = len(gs)
        gs = postprocess(gs, pw, self.gripper, score_threshold=None, top_k=top_k, nms=nms)
        st["after_view_check_and_nms"] = len(gs)
        if before and not len(gs):
            st["reason"] = "every grasp collided with the observed cloud or had too few points between the fingers"
        st["seconds"] = round(time.perf_counter() - t0, 3)
        self.last_stages = st
        self.last_T_world_input = T
        return gs.transform(invert_pose(T))


def grasp_table(gs: GraspSet, top: int) -> str:
    lines = ["  #  score   position (m)               approach                  closing axis              width",
             "---  -----  -------------------------  ------------------------  ------------------------  -----"]
    for i in range(min(top, len(gs))):
        p, a, y = gs.centers[i], gs.approach[i], gs.closing_axis[i]
        lines.append(f"{i:3d}  {gs.scores[i]:.3f}  ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f})  "
                     f"({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})  ({y[0]:+.2f}, {y[1]:+.2f}, {y[2]:+.2f})  {gs.widths[i]:.3f}")
    return "\n".join(lines)


def write_output(path: str, gs: GraspSet, gripper: GripperConfig, stages: dict) -> None:
    ext = os.path.splitext(path)[1].lower()
    tmp = f"{path}.tmp{ext}"
    if ext == ".json":
        doc = {"grasps": [{"pose": gs.poses[i].tolist(), "width": float(gs.widths[i]), "score": float(gs.scores[i])}
                          for i in range(len(gs))], "gripper": gripper.to_dict(), "stages": stages}
        Path(tmp).write_text(json.dumps(doc, indent=1))
    elif ext == ".npz":
        gs.save(tmp)
    elif ext == ".npy":
        np.save(tmp, gs.to_graspnet_array())
    else:
        raise InputError(f"--output must end in .json, .npz or .npy, got {path!r}")
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m regnet.infer", description="6-DoF grasps for a point cloud (REGNet).")
    p.add_argument("cloud", nargs="?", help=".ply/.pcd/.xyz/.npy/.npz point cloud (metres, or see --scale)")
    p.add_argument("--depth", help="depth image instead of a cloud (with --intrinsics)")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"))
    p.add_argument("--depth-scale", type=float, default=1000.0, help="depth units per metre (default 1000: mm)")
    p.add_argument("--rgb", help="colour image matching --depth")
    p.add_argument("--scale", type=float, default=1.0, help="factor to metres for the cloud (0.001 for mm)")
    p.add_argument("--extrinsics", help="4x4 camera-to-world text file (world: z up, table at z = 0)")
    p.add_argument("--workspace", nargs=2, type=float, metavar=("HEIGHT", "RADIUS"), default=(0.35, 0.5),
                   help="crop above the table, metres (default 0.35 0.5)")
    p.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    p.add_argument("--gripper", help="GripperConfig JSON; warns when it differs from the checkpoint's")
    p.add_argument("--top-k", type=int, default=1000)
    p.add_argument("--score-threshold", type=float, default=0.5)
    p.add_argument("--nms", dest="nms", action="store_true", default=True, help="non-maximum suppression (default)")
    p.add_argument("--no-nms", dest="nms", action="store_false", help="skip non-maximum suppression")
    p.add_argument("--output", help="grasps.json | grasps.npz | grasps.npy (17-column GraspNet-API)")
    p.add_argument("--render", help="write a PNG picture of the cloud and grippers")
    p.add_argument("--export", help="write the cloud with gripper meshes (.ply or .glb)")
    p.add_argument("--bf16", action="store_true", help="bf16 autocast")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--show", type=int, default=10, help="grasps listed on stdout")
    p.add_argument("--verbose", action="store_true", help="per-stage counts and timings; tracebacks on errors")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    args = p.parse_args(argv)
    try:
        if (args.cloud is None) == (args.depth is None):
            raise InputError("give either a cloud file or --depth with --intrinsics")
        if args.depth:
            if not args.intrinsics:
                raise InputError("--depth needs --intrinsics FX FY CX CY")
            pts, cols = cloud_from_depth(args.depth, tuple(args.intrinsics), args.depth_scale, args.rgb)
        else:
            pts, cols = read_cloud(args.cloud, args.scale)
        T = read_extrinsics(args.extrinsics) if args.extrinsics else None
        det = GraspDetector.from_pretrained(args.weights, workspace_height=args.workspace[0],
                                            workspace_radius=args.workspace[1])
        if args.gripper:
            try:
                g = GripperConfig.from_dict(json.loads(Path(args.gripper).read_text()))
            except (OSError, ValueError) as e:
                raise InputError(f"--gripper {args.gripper}: {e}") from None
            if g != det.model.gripper and not args.quiet:
                print(f"warning: --gripper differs from the checkpoint's gripper {det.model.gripper.to_dict()}; "
                      "collision checks use yours", file=sys.stderr)
            det.gripper = g
        gs = det(pts, cols, T_world_input=T, score_threshold=args.score_threshold, top_k=args.top_k, nms=args.nms,
                 seed=args.seed, bf16=args.bf16)
        if args.output:
            write_output(args.output, gs, det.gripper, det.last_stages)
        if args.render or args.export:
            from .render import export_scene, render_grasps, write_png

            up = det.last_T_world_input[2, :3]  # the table normal in the input frame
            if args.render:
                write_png(args.render, render_grasps(pts, cols, gs, det.gripper, up=up))
            if args.export:
                export_scene(args.export, pts, cols, gs, det.gripper)
    except (InputError, CheckpointError, ValueError) as e:
        if args.verbose:
            traceback.print_exc()
        print(f"regnet.infer: error: {e}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"{len(gs)} grasps (input frame), best first")
        print(grasp_table(gs, args.show))
        if args.verbose or not len(gs):
            print(json.dumps(det.last_stages))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
