"""Reading the generator's view files for training and evaluation.

A view file (``datagen``'s ``*_view_*.npz``) holds the observed cloud in the
network's frame (``points``, ``colors`` uint8, ``object_id`` with 0 = table),
the labels ``confidence`` (c_p of eq. 1) and the scene's grasp set G
(``grasp_poses`` with finger-base origins, ``grasp_scores``). Each item is
sampled to the model's ``num_points`` with a generator seeded by (seed,
epoch, index), so runs are reproducible and every epoch sees a new sample.
"""

from __future__ import annotations

import glob
import json
import os
from dataclasses import dataclass

import numpy as np
import torch

from .geometry.gripper import GripperConfig
from .model.targets import SceneTargets


def view_files(root: str | os.PathLike) -> list[str]:
    """Sorted view files under ``root`` (recursively)."""
    files = sorted(glob.glob(os.path.join(os.fspath(root), "**", "*_view_*.npz"), recursive=True))
    return [f for f in files if not os.path.basename(f).startswith(".")]


def dataset_gripper(root: str | os.PathLike) -> GripperConfig | None:
    """The GripperConfig stored in the dataset's manifest, if any."""
    m = os.path.join(os.fspath(root), "manifest.json")
    if not os.path.exists(m):
        return None
    with open(m) as f:
        data = json.load(f)
    g = data.get("gripper")
    return GripperConfig.from_dict(g) if g else None


@dataclass
class ColorAugment:
    """The authors' colour augmentation: table rgb times U[0,1) per channel,
    object rgb times (1 - U[0,1)/5) per channel, drawn per sample."""

    enabled: bool = True


class ViewDataset(torch.utils.data.Dataset):
    """Generator views as ``(xyz (N,3), rgb (N,3), SceneTargets)`` items."""

    def __init__(self, root: str | os.PathLike, num_points: int, gripper: GripperConfig, augment: bool = False,
                 seed: int = 0, files: list[str] | None = None):
        self.files = files if files is not None else view_files(root)
        if not self.files:
            raise ValueError(f"no generator view files (*_view_*.npz) under {root}")
        self.num_points, self.gripper, self.augment, self.seed = num_points, gripper, augment, seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int):
        rng = np.random.default_rng([self.seed, self.epoch, i])
        with np.load(self.files[i], allow_pickle=False) as d:
            pts, col, obj = d["points"], d["colors"], d["object_id"]
            conf, poses, scores = d["confidence"], d["grasp_poses"], d["grasp_scores"]
            scene_file = str(d["scene_file"]) if "scene_file" in d.files else None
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
            table = obj[sel] == 0
            rgb[table] *= rng.uniform(0, 1, 3).astype(np.float32)
            rgb[~table] *= (1 - rng.uniform(0, 1, 3) / 5).astype(np.float32)
        t = SceneTargets.from_poses(conf[sel].astype(np.float32), poses, scores, self.gripper, scene_points)
        return torch.from_numpy(pts[sel].astype(np.float32)), torch.from_numpy(rgb), t


def collate(items):
    xyz = torch.stack([it[0] for it in items])
    rgb = torch.stack([it[1] for it in items])
    return xyz, rgb, [it[2] for it in items]
