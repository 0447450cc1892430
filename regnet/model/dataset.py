"""The generator's view files as a torch ``Dataset`` for training (their schema and checks, torch-free:
:mod:`regnet.io.views`).

Each item is sampled to the model's ``num_points`` with a generator seeded by (seed, epoch, index), so runs
are reproducible and every epoch sees a new sample.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from ..core.inputs import InputError
from ..geometry.gripper import GripperConfig
from ..io.views import HOLD_TARGETS, hold_targets, view_files
from .targets import SceneTargets


class ViewDataset(torch.utils.data.Dataset):
    """Generator views as ``(xyz (N,3), rgb (N,3), SceneTargets)`` items."""

    def __init__(self, root: str | os.PathLike, num_points: int, gripper: GripperConfig, augment: bool = False,
                 seed: int = 0, files: list[str] | None = None, hold: dict[str, dict[int, np.ndarray]] | None = None,
                 hold_target: str = "set"):
        self.files = files if files is not None else view_files(root)
        if not self.files:
            raise ValueError(f"no generator view files (*_view_*.npz) under {root}")
        self.num_points, self.gripper, self.augment, self.seed = num_points, gripper, augment, seed
        self.hold = hold
        """Physical labels (:func:`read_hold_labels`) by the real path of each view file's folder; with them a
        view's ground truth is :func:`hold_targets` of its scene's margins: with ``hold_target="set"`` the grasps
        that hold, with their scores; with ``"score"`` every labelled grasp, scored by the hold score (0 where it
        slips), so that what is a grasp at all (the RN's y) stays the geometric label."""
        if hold_target not in HOLD_TARGETS:
            raise ValueError(f"hold_target must be one of {', '.join(HOLD_TARGETS)}, got {hold_target!r}")
        self.hold_target = hold_target
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int):
        rng = np.random.default_rng([self.seed, self.epoch, i])
        with np.load(self.files[i], allow_pickle=False) as d:
            pts, col, obj = d["points"], d["colors"], d["object_id"]
            conf, poses, scores = d["confidence"], d["grasp_poses"], d["grasp_scores"]
            scene_file = str(d["scene_file"]) if "scene_file" in d.files else None
            scene_index = int(d["scene_index"]) if "scene_index" in d.files else None
        if self.hold is not None:
            margin = self.hold[os.path.realpath(os.path.dirname(self.files[i]))][scene_index]
            if len(margin) != len(poses):
                raise InputError(f"{self.files[i]}: {len(poses)} grasps, its physical labels {len(margin)}")
            keep, scores = hold_targets(margin)
            if self.hold_target == "set":
                poses, scores = poses[keep], scores[keep]
        scene_points = None
        if scene_file is not None:  # the complete scene cloud, for the RN's collision label
            sf = os.path.join(os.path.dirname(self.files[i]), scene_file)
            if os.path.exists(sf):
                with np.load(sf, allow_pickle=False) as d:
                    scene_points = d["scene_points"].astype(np.float32)
        n = len(pts)
        sel = rng.choice(n, self.num_points, replace=n < self.num_points)
        rgb = col[sel].astype(np.float32)
        if col.dtype == np.uint8:
            rgb /= 255.0
        if self.augment:
            table = obj[sel] <= 0  # the table, and the walls (-1) and distractors (-2) of datagen --preset real
            rgb[table] *= rng.uniform(0, 1, 3).astype(np.float32)
            rgb[~table] *= (1 - rng.uniform(0, 1, 3) / 5).astype(np.float32)
        t = SceneTargets.from_poses(conf[sel].astype(np.float32), poses, scores, self.gripper, scene_points)
        return torch.from_numpy(pts[sel].astype(np.float32)), torch.from_numpy(rgb), t


def collate(items):
    xyz = torch.stack([it[0] for it in items])
    rgb = torch.stack([it[1] for it in items])
    return xyz, rgb, [it[2] for it in items]
