"""Draw a view file headless: ``python -m datagen.show FILE --png out.png``.

A small software rasteriser (numpy + zlib, no display, no matplotlib): the
view's points are splatted from the view's own camera, coloured by the point
grasp confidence ``c_p`` (grey = 0 through yellow to red = 1), and some of
the best grasps are drawn as gripper outlines (palm and finger boxes from
:class:`regnet.geometry.GripperConfig`, green).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from regnet.render import write_png

__all__ = ["confidence_colors", "main", "render_png", "write_png"]


def confidence_colors(c: np.ndarray) -> np.ndarray:
    """Map c_p in [0, 1] to rgb uint8: grey (0) -> yellow (0.5) -> red (1)."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)[:, None]
    grey = np.array([150.0, 150.0, 150.0])
    yellow = np.array([250.0, 220.0, 40.0])
    red = np.array([220.0, 20.0, 20.0])
    lo = grey + (yellow - grey) * np.minimum(c, 0.5) * 2
    out = np.where(c <= 0.5, lo, yellow + (red - yellow) * (c - 0.5) * 2)
    return out.astype(np.uint8)


def _draw_line(img: np.ndarray, p0: np.ndarray, p1: np.ndarray, color: Sequence[int]) -> None:
    H, W, _ = img.shape
    n = int(max(abs(p1[0] - p0[0]), abs(p1[1] - p0[1]), 1)) + 1
    if n > 4 * (H + W):
        return
    t = np.linspace(0.0, 1.0, n)
    x = np.round(p0[0] + (p1[0] - p0[0]) * t).astype(int)
    y = np.round(p0[1] + (p1[1] - p0[1]) * t).astype(int)
    ok = (x >= 0) & (x < W) & (y >= 0) & (y < H)
    img[y[ok], x[ok]] = color


def render_png(view: dict, gripper, max_grasps: int = 30, background: int = 255) -> np.ndarray:
    """Rasterise a loaded view (dict of arrays) to an (H, W, 3) uint8 image."""
    K = np.asarray(view["camera_intrinsics"], np.float64)
    T = np.asarray(view["camera_pose"], np.float64)
    W = int(round(2 * (K[0, 2] + 0.5)))
    H = int(round(2 * (K[1, 2] + 0.5)))
    img = np.full((H, W, 3), background, np.uint8)
    Rcw = T[:3, :3].T
    tcw = -Rcw @ T[:3, 3]

    def project(pw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pc = pw @ Rcw.T + tcw
        z = pc[:, 2]
        zs = np.where(z > 1e-6, z, np.nan)
        return np.stack([K[0, 0] * pc[:, 0] / zs + K[0, 2], K[1, 1] * pc[:, 1] / zs + K[1, 2]], axis=1), z

    pts = np.asarray(view["points"], np.float64)
    uv, z = project(pts)
    col = confidence_colors(np.asarray(view["confidence"], np.float64))
    ok = np.isfinite(uv).all(axis=1)
    ui = np.round(uv[ok]).astype(int)
    zi, ci = z[ok], col[ok]
    order = np.argsort(-zi)  # far first, near overwrites
    ui, ci = ui[order], ci[order]
    for dx in (0, 1):
        for dy in (0, 1):
            x, y = ui[:, 0] + dx, ui[:, 1] + dy
            m = (x >= 0) & (x < W) & (y >= 0) & (y < H)
            img[y[m], x[m]] = ci[m]
    poses = np.asarray(view["grasp_poses"], np.float64)
    scores = np.asarray(view["grasp_scores"], np.float64)
    if len(poses):
        rng = np.random.default_rng(0)
        top = np.argsort(-scores)[: max(1, 4 * max_grasps)]
        pick = rng.choice(top, size=min(max_grasps, len(top)), replace=False)
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        for g in pick:
            for center, half in gripper.gripper_mesh_boxes().values():
                corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + center
                cw = corners @ poses[g, :3, :3].T + poses[g, :3, 3]
                cuv, cz = project(cw)
                if not np.all(np.isfinite(cuv)):
                    continue
                for a, b in edges:
                    _draw_line(img, cuv[a], cuv[b], (20, 160, 40))
    return img


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: draw one view file to a PNG."""
    p = argparse.ArgumentParser(prog="python -m datagen.show", description="Draw a datagen view file (c_p colours, grasp outlines) to a PNG, headless.")
    p.add_argument("file", help="a scene_XXXXX_view_K.npz file")
    p.add_argument("--png", required=True, help="output PNG path")
    p.add_argument("--grasps", type=int, default=30, help="number of grasps to outline (default 30)")
    args = p.parse_args(argv)
    from regnet.geometry import GripperConfig

    path = Path(args.file)
    try:
        with np.load(path, allow_pickle=False) as z:
            view = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        p.error(f"{path}: cannot read view file ({e})")
    missing = [k for k in ("points", "confidence", "camera_pose", "camera_intrinsics", "grasp_poses", "grasp_scores") if k not in view]
    if missing:
        p.error(f"{path}: not a datagen view file (missing {', '.join(missing)})")
    gripper = GripperConfig()
    man = path.parent / "manifest.json"
    if man.exists():
        try:
            gripper = GripperConfig.from_dict(json.loads(man.read_text())["gripper"])
        except (KeyError, ValueError, OSError):
            pass
    img = render_png(view, gripper, args.grasps)
    try:
        write_png(args.png, img)
    except OSError as e:
        p.error(f"cannot write {args.png}: {e}")
    print(f"wrote {args.png} ({img.shape[1]}x{img.shape[0]})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
