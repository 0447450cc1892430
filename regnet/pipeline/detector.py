"""``GraspDetector``: grasps for a raw capture, the Python face of ``python -m regnet.infer``.

The pipeline, in small steps (each stage's counts are in :attr:`Detections.stages`):

1. :func:`regnet.pipeline.capture.prepare_capture`: voxel grid, support plane (or the given
   frame, or ``no_table``), objects / structure / removed points, tiles of the
   training extent;
2. the network on every tile, moved to the origin like a training view
   (:meth:`RegNet.detect`), each turned ``views`` times;
3. the one post-processing pipeline, :mod:`regnet.pipeline.postprocess` (also that of
   ``regnet.evaluate``'s top-k figures and ``benchmarks.timing``'s processing time):
   each pass's best grasps moved back to the world frame, the view rule against every
   kept point (walls included), each grasp's object (a grasp that closes on no object
   point is dropped), each object's best score tier, optionally only some objects,
   selection (:mod:`regnet.pipeline.selection`: the ranking key), per-object NMS by the key,
   the best ``per_object`` grasps of each object, and the survivors' hands checked
   once more against the kept points at full resolution.
4. optionally, a hold model (:mod:`regnet.pipeline.hold`) re-orders the first grasps by their
   probability of holding when executed (:attr:`Detections.hold_probabilities`).

Grasps come back in the input's frame (``T_input_grasp``), with
``GraspSet.object_ids``; their scores are the network's P(y=1) and the ranking key
is :attr:`Detections.rank_keys`. A detector holds no per-call state: one instance may
serve several threads (calls with the same arguments give the same result).
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from ..core.defaults import HOLD_MODEL_AUTO
from ..core.inputs import CheckpointError, InputError, check_checkpoint_file
from ..geometry.frames import invert_pose
from ..geometry.grasp_set import GraspSet
from ..geometry.gripper import GripperConfig
from ..geometry.presets import GripperMismatch, describe, shipped_weights_for, weights_gripper_problem
from ..io.clouds import check_cloud, check_colors
from ..io.poses import check_rigid
from ..model.checkpoint import load_checkpoint
from ..model.holdnet import HoldNet
from ..model.network import GroupFallback, RegNet
from ..model.precision import Precision, choose_precision, torch_device
from . import postprocess as pp
from .capture import CaptureConfig, PreparedCapture, prepare_capture
from .config import DetectorConfig
from .hold import HoldModel, hold_model_for, load_hold_model
from .postprocess import NetworkPass, PostprocessConfig
from .selection import SelectionConfig, SelectionFeatures



class Detections(NamedTuple):
    """What one call returns."""

    grasps: GraspSet
    """Grasps in the input frame, best first, each with its ``object_ids`` (1..K)."""
    T_world_input: np.ndarray
    """``(4, 4)`` input -> world (z up, support plane at z = 0)."""
    capture: PreparedCapture
    """The labelled, downsampled capture in the world frame (points, labels, tiles)."""
    stages: dict
    """What each stage kept, and seconds."""
    rank_keys: np.ndarray | None = None
    """``(n,)`` each grasp's ranking key, descending (:class:`regnet.pipeline.selection.Ranked`; without selection the
    score). The grasps' ``scores`` stay the network's P(y=1)."""
    hold_probabilities: np.ndarray | None = None
    """``(n,)`` the hold model's P(held) of each grasp (:mod:`regnet.pipeline.hold`; it re-orders the first
    ones by it); None where no hold model ran."""

    def on_objects(self, objects, flag: str = "objects") -> "Detections":
        """Only the grasps (keys, hold probabilities) on the object ids ``objects`` (InputError naming ``flag`` for
        an id the capture lacks)."""
        m = pp.object_mask(self.grasps, objects, self.capture.num_objects, flag)
        return self._replace(grasps=self.grasps[m], rank_keys=None if self.rank_keys is None else self.rank_keys[m],
                             hold_probabilities=None if self.hold_probabilities is None else self.hold_probabilities[m])


class Candidates(NamedTuple):
    """One capture's grasps before selection and NMS (:meth:`GraspDetector.candidates`), and what the
    remaining steps need: :meth:`GraspDetector.finish` turns them into :class:`Detections`. Everything
    is in the world frame (z up, support plane at z = 0)."""

    grasps: GraspSet
    """View-valid grasps on objects, with ``object_ids``, in the network's order (P(y=1), best first)."""
    network_grasps: int
    """Grasps the network returned (each pass's best ``top_k``), before the view rule."""
    points: np.ndarray
    """``(N, 3)`` the finite input points at full resolution (the seen-free check's rays; those kept as
    objects, table or structure are the final hand check's obstacles)."""
    T_world_camera: np.ndarray | None
    """``(4, 4)`` the camera's pose, or None where unknown (the seen-free check is skipped)."""
    camera_note: str | None
    """How the camera's pose was found when none was given (the selection's stage note), else None."""
    T_world_input: np.ndarray
    """``(4, 4)`` input -> world."""
    capture: PreparedCapture
    """The labelled, downsampled capture (its points carry the normals of the antipodal check)."""
    stages: dict
    """What each stage kept so far, and seconds (:attr:`Detections.stages`)."""
    started: float
    """``time.perf_counter()`` at the call's start."""
    config: PostprocessConfig
    """The post-processing settings of this call (its thresholds and ``top_k``, the detector's NMS)."""
    no_table: bool = False
    """Whether the capture is one segmented object without a table (the hold model then does not run: its
    measures are heights over the table)."""


def _as_array(a, name: str) -> np.ndarray:
    """``(N, 3)`` float64 from a numpy array, a list or a torch tensor of any float dtype (bf16,
    requires_grad and all); raises InputError naming ``name``."""
    if isinstance(a, torch.Tensor):
        a = a.detach().to("cpu", torch.float64).numpy()
    try:
        arr = np.asarray(a)
    except Exception as e:  # noqa: BLE001
        raise InputError(f"{name}: not an array ({e})") from None
    if arr.dtype.kind not in "uif":
        raise InputError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must have shape (N, 3), got {arr.shape}")
    return arr.astype(np.float64)


def check_pose(T, name: str = "T_world_input") -> np.ndarray:
    """A rigid ``(4, 4)`` transform from a numpy array, a list or a tensor (:func:`~regnet.io.poses.check_rigid`)."""
    if isinstance(T, torch.Tensor):
        T = T.detach().to("cpu", torch.float64).numpy()
    return check_rigid(T, name)


def _default_camera(points: np.ndarray, no_table_frame: bool) -> tuple[np.ndarray | None, str]:
    """The camera pose assumed when none is given: the input frame's origin, looking along +z (a depth
    image's cloud, a cloud in its camera's frame), unless the input is a ``no_table`` object frame or more
    than 2% of its points lie at z <= 0 (not in front of a camera there). Returns the pose (or None: the
    seen-free check is skipped) and a note for the stages."""
    if no_table_frame:
        return None, "no camera pose (a --no-table frame): the seen-free hand check was skipped"
    behind = float(np.mean(points[:, 2] <= 0.0)) if len(points) else 0.0
    if behind > 0.02:
        return None, (f"{behind:.0%} of the points lie at z <= 0, so the input is not a camera frame: the seen-free "
                      "hand check was skipped (give the camera's pose: T_input_camera, --camera-pose)")
    return np.eye(4), "camera at the input frame's origin"


def _table_grid(xyz: np.ndarray, spacing: float, margin: float = 0.1) -> np.ndarray:
    """Points of a square grid at z = 0 under ``xyz`` (its xy extent plus ``margin``), ``spacing`` apart."""
    lo, hi = xyz[:, :2].min(axis=0) - margin, xyz[:, :2].max(axis=0) + margin
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing), indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])


class GraspDetector:
    """Detector for raw captures: capture stages, the network per tile, the one post-processing pipeline.

    Args:
        model: a trained :class:`RegNet` (its gripper is the default gripper).
        config: every setting of the steps (:class:`~regnet.pipeline.config.DetectorConfig`; default: its
            defaults, ``regnet-infer``'s). Keyword ``settings`` (its field names: ``views=6``,
            ``per_object=2``, ``min_hold=0.5``, ...) override its fields, validated alike.
        gripper: the hand that checks every proposal and whose grasps are returned (default: the model's, the
            hand the weights were trained for): the view rule, the collision checks at full resolution (its
            body too), the table plane and the selection use it. A hand whose opening or finger length is too
            far from the weights' is refused (:class:`~regnet.geometry.presets.GripperMismatch`) unless
            ``any_gripper``.
        capture: the capture stages' finer settings (:class:`~regnet.pipeline.capture.CaptureConfig`; its
            ``workspace_height`` is the config's).
        selection: the selection checks' parameters when ``config.selection`` is on
            (:class:`~regnet.pipeline.selection.SelectionConfig`), or None to switch them off (the same as
            ``selection=False`` in the config).
        object_fallback: how many best points an object the network scores low gets as extra centres, above
            what point score (:class:`~regnet.model.network.GroupFallback`), when ``config.object_fallback`` is
            on; None switches it off.
        hold_model: re-rank the grasps by P(held) and drop those below ``config.min_hold``
            (:mod:`regnet.pipeline.hold`; fitted for the model's weights), or None for the selection's order
            (``config.min_hold`` then does nothing; a ``min_hold`` keyword above 0 is refused).
            :meth:`from_pretrained` loads the one beside the weights by default.
    """

    def __init__(self, model: RegNet, config: DetectorConfig | None = None, *, gripper: GripperConfig | None = None,
                 capture: CaptureConfig | None = None, selection: SelectionConfig | None | bool = True,
                 object_fallback: GroupFallback | None | bool = True, hold_model: HoldModel | None = None,
                 any_gripper: bool = False, **settings):
        self.model = model.eval()
        self.gripper = gripper or model.gripper
        problem = None if any_gripper else weights_gripper_problem(model.gripper, self.gripper)
        if problem:
            raise GripperMismatch(problem)
        self.config: DetectorConfig = self.merged_config(config, capture, selection, object_fallback, **settings)
        self._selection = selection if isinstance(selection, SelectionConfig) else SelectionConfig()
        self._fallback = object_fallback if isinstance(object_fallback, GroupFallback) else GroupFallback()
        self._capture = dataclasses.replace(capture or CaptureConfig(), workspace_height=self.config.workspace_height)
        self.precision: Precision = choose_precision(self.config.precision, self._device(), "precision")
        if hold_model is not None and not isinstance(hold_model, (HoldModel, HoldNet)):
            raise InputError(f"hold_model must be a HoldModel, a HoldNet or None, got {type(hold_model).__name__}")
        self.hold_model = hold_model
        self.hold_source: str | None = None if hold_model is None else type(hold_model).__name__
        """The hold model's file name (:meth:`from_pretrained`; its class where one was given), None without
        one; the output's ``hold_model`` stage where it ran."""
        self.weights_path: Path | None = None
        """The checkpoint file :meth:`from_pretrained` loaded (None where the model was given)."""
        if hold_model is None and settings.get("min_hold"):  # asked for here, not a config's default
            raise InputError("min_hold needs a hold model (none was given or found beside the weights)")

    @staticmethod
    def merged_config(config: DetectorConfig | None = None, capture: CaptureConfig | None = None,
                      selection: SelectionConfig | None | bool = True, object_fallback: GroupFallback | None | bool = True,
                      **settings) -> DetectorConfig:
        """The validated config of the constructor's arguments: ``config`` (default: the defaults) with the
        keyword ``settings``; a :class:`~regnet.model.precision.Precision` already chosen counts by its name,
        ``capture``'s workspace height where neither ``config`` nor ``settings`` give one, and ``selection`` /
        ``object_fallback`` None or False switch those steps off."""
        if isinstance(settings.get("precision"), Precision):  # a choice already made: its name
            settings["precision"] = settings["precision"].name
        if capture is not None and "workspace_height" not in settings and config is None:
            settings["workspace_height"] = capture.workspace_height  # the capture's, unless the config says
        if selection is None or selection is False:
            settings["selection"] = False
        elif not isinstance(selection, (SelectionConfig, bool)):
            raise InputError(f"selection must be a SelectionConfig, a bool or None, got {type(selection).__name__}")
        if object_fallback is None or object_fallback is False:
            settings["object_fallback"] = False
        return (config or DetectorConfig()).replace(**settings)

    # the settings, read from the config (one place)
    @property
    def views(self) -> int:
        return self.config.views

    @property
    def batch(self) -> int:
        return self.config.batch

    @property
    def per_object(self) -> int:
        return self.config.per_object

    @property
    def keep_failed(self) -> bool:
        return self.config.keep_failed

    @property
    def min_hold(self) -> float | None:
        return self.config.min_hold

    @property
    def capture(self) -> CaptureConfig:
        """The capture stages' settings (the config's ``workspace_height``)."""
        return self._capture

    @property
    def selection(self) -> SelectionConfig | None:
        """The selection checks' settings, or None where the config switches them off."""
        if not self.config.selection:
            return None
        if self.config.max_torque is None:  # a SelectionConfig given whole keeps its own check
            return self._selection
        return dataclasses.replace(self._selection, max_torque=self.config.max_torque)

    @property
    def object_fallback(self) -> GroupFallback | None:
        return self._fallback if self.config.object_fallback else None

    def _device(self) -> torch.device:
        p = next(self.model.parameters(), None)
        return p.device if p is not None else torch.device("cpu")

    @classmethod
    def from_pretrained(cls, path: str | os.PathLike | None = None, device: str = "cpu",
                        hold: bool | str | os.PathLike = HOLD_MODEL_AUTO, config: DetectorConfig | None = None,
                        **kw) -> "GraspDetector":
        """Loads ``path`` (default: the shipped weights, :func:`~regnet.geometry.presets.shipped_weights_for`: those
        fine-tuned for the ``gripper=`` preset where they are shipped, e.g. the Panda's) and a hold model
        (:mod:`regnet.pipeline.hold`): with
        ``hold="auto"`` (the default) the HoldNet beside the weights where there is one, else none; with
        ``True`` the hold model fitted for those weights (:func:`~regnet.pipeline.hold.hold_model_path`, an
        error where there is none); with a path that file; with False none. ``config`` and ``kw`` as the
        constructor's. Raises CheckpointError if a file is missing or corrupted."""
        if path is not None:
            check_checkpoint_file(path)  # 123 or None-like junk: the checkpoint error, not a TypeError
        p = Path(path) if path is not None else shipped_weights_for(kw.get("gripper"))
        if path is None and not p.exists():
            raise CheckpointError(f"no shipped weights at {p}: this build has none yet; train with "
                                  "`python -m regnet.train` and pass --weights RUN/last.pt")
        dev = torch_device(device)  # before the load: a bad device fails fast
        cls.merged_config(config, **{k: v for k, v in kw.items() if k not in ("gripper", "hold_model", "any_gripper")})
        model, _ = load_checkpoint(p)
        hp = hold_model_for(p, hold)
        if hp is not None:
            kw["hold_model"] = load_hold_model(hp)
        det = cls(model.to(dev), config, **kw)
        if hp is not None:
            det.hold_source = hp.name
        det.weights_path = p
        return det

    # ------------------------------------------------------------------ one call
    def __call__(self, points, colors=None, T_world_input=None, score_threshold: float | None = None,
                 top_k: int | None = None, nms: bool | None = None, seed: int | None = None,
                 precision: str | None = None, no_table: bool = False, instance: np.ndarray | None = None,
                 objects: tuple[int, ...] | None = None, num_centers: int | None = None,
                 T_input_camera=None) -> Detections:
        """Grasps for one capture.

        Args:
            points: ``(N, 3)`` metres in the input frame (a camera frame, or any frame with ``T_world_input``).
            colors: ``(N, 3)`` rgb in [0, 1] (or 0-255) or None.
            T_world_input: known input -> world transform (world z up, table at z = 0); None: found.
            score_threshold, top_k, nms, seed, precision: this call's values of the config's fields (None: the
                config's; :class:`~regnet.pipeline.config.DetectorConfig`).
            no_table: one segmented object, no visible table (input frame z up; see prepare_capture).
            instance: ``(N,)`` user instance ids per point (0 = background): objects are these instances.
            objects: only grasps on these object ids (of :attr:`PreparedCapture.labels`).
            num_centers: grasp centres per tile (default: the model's k1).
            T_input_camera: ``(4, 4)`` pose of the camera that saw the points, in the input frame (default:
                the identity, the input is in the camera's frame, as unprojected depth; with ``no_table`` and
                no ``T_world_input`` the input is not a camera frame and the seen-free hand check is skipped).

        Raises:
            InputError: bad arguments or a capture without a usable table / workspace.
        """
        cfg = self.config.given(score_threshold=score_threshold, top_k=top_k, nms=nms, seed=seed,
                                precision=precision)
        c = self.candidates(points, colors, T_world_input, no_table=no_table, instance=instance, objects=objects,
                            num_centers=num_centers, T_input_camera=T_input_camera, config=cfg)
        res = self.finish(c, self.selection, cfg.nms)
        res.stages["detector"] = cfg.to_dict()  # the settings of this call, in every output's metadata
        # the hand that checked the grasps, and the one the weights were trained for (each with its preset name)
        res.stages["gripper"] = {"checked": describe(self.gripper), "weights": describe(self.model.gripper)}
        return res

    def candidates(self, points, colors=None, T_world_input=None, score_threshold: float | None = None,
                   top_k: int | None = None, seed: int | None = None, precision: str | None = None,
                   no_table: bool = False, instance: np.ndarray | None = None, objects: tuple[int, ...] | None = None,
                   num_centers: int | None = None, T_input_camera=None,
                   config: DetectorConfig | None = None) -> Candidates:
        """The capture, the network and the pipeline's first steps (:func:`regnet.pipeline.postprocess.candidates`;
        arguments as :meth:`__call__`, or a whole ``config``): the grasps that selection and NMS then order and
        thin. ``self(...)`` is ``self.finish(self.candidates(...), self.selection, nms)``; the two halves let a
        study rank one capture's candidates under several selection settings."""
        t0 = time.perf_counter()
        cfg = (config or self.config).given(score_threshold=score_threshold, top_k=top_k, seed=seed,
                                            precision=precision)
        pts = _as_array(points, "points")
        col = None if colors is None else check_colors(_as_array(colors, "colors"), len(pts))
        if num_centers is not None and (not isinstance(num_centers, (int, np.integer)) or num_centers < 1):
            raise InputError(f"num_centers must be a positive integer, got {num_centers!r}")
        prec = self.precision if cfg.precision == self.config.precision else choose_precision(
            cfg.precision, self._device(), "precision")
        T_given = None if T_world_input is None else check_pose(T_world_input)
        T_cam = None if T_input_camera is None else check_pose(T_input_camera, "T_input_camera")
        finite = check_cloud(pts)
        pts = pts[finite]
        if col is not None:
            col = col[finite]
        inst = None
        if instance is not None:
            inst = np.asarray(instance).reshape(-1)
            if len(inst) != len(finite) or inst.dtype.kind not in "ui":
                raise InputError(f"instance must be ({len(finite)},) integer ids, got {inst.shape} {inst.dtype}")
            inst = inst[finite].astype(np.int64)
        cap = prepare_capture(pts, col, self.capture, T_given, no_table, cfg.seed, inst)
        st = dict(cap.stages)
        st["finite_points"] = int(len(pts))
        st["seconds_capture"] = round(time.perf_counter() - t0, 3)

        pcfg = self.postprocess_config(cfg)
        passes = self._network(cap, pcfg.network_threshold, cfg.seed, prec, num_centers, st, virtual_table=no_table)
        g = pp.candidates(passes, cap, self.gripper, pcfg, None if no_table else 0.0, objects, st)
        T = cap.T_world_input
        world = pts @ T[:3, :3].T + T[:3, 3]
        note = None
        if T_cam is None:
            T_cam, note = _default_camera(pts, no_table and T_given is None)
        T_world_camera = None if T_cam is None else T @ T_cam
        return Candidates(g, st["network_grasps"], world, T_world_camera, note, T, cap, st, t0, pcfg, bool(no_table))

    def postprocess_config(self, config: DetectorConfig | None = None,
                           selection: SelectionConfig | None | str = "detector") -> PostprocessConfig:
        """The :class:`~regnet.pipeline.postprocess.PostprocessConfig` of a detector config (default: the
        detector's; ``selection``: ``"detector"`` for the detector's own checks)."""
        c = config or self.config
        return PostprocessConfig(keep_threshold=c.score_threshold, fallback_threshold=c.fallback_threshold,
                                 last_resort=c.object_fallback, top_k=c.top_k, per_object=c.per_object, nms=c.nms,
                                 nms_translation=c.nms_translation, nms_rotation_deg=c.nms_rotation_deg,
                                 keep_failed=c.keep_failed, min_hold=c.min_hold if self.hold_model is not None else None,
                                 selection=self.selection if isinstance(selection, str) else selection)

    def finish(self, c: Candidates, selection: SelectionConfig | None, nms: bool = True,
               features: SelectionFeatures | None = None) -> Detections:
        """The pipeline's last steps on :meth:`candidates`' output (:func:`regnet.pipeline.postprocess.finish`):
        selection with ``selection`` (None: the network's order), per-object NMS (when ``nms``), the
        full-resolution hand check and, with a hold model, the re-rank by P(held) (and ``min_hold``'s floor).
        ``features``: the candidates' :func:`~regnet.pipeline.selection.selection_features`, if already computed
        (the same for every ``selection`` with the same measuring settings)."""
        st = dict(c.stages)
        if selection is not None and c.camera_note is not None:
            st["selection"] = c.camera_note
        cfg = dataclasses.replace(c.config, selection=selection, nms=nms)
        hm = self.hold_model
        if hm is None:
            if self.config.min_hold:
                st["hold"] = f"no hold model: the selection's order, min_hold {self.config.min_hold} not applied"
        elif not c.no_table and not hm.fits(self.gripper):
            st["hold"] = ("the hold model was fitted for another gripper: not used"
                          + (f"; min_hold {cfg.min_hold} not applied" if cfg.min_hold else ""))
            hm, cfg = None, dataclasses.replace(cfg, min_hold=None)
        elif c.no_table:  # said, not silently skipped
            st["hold"] = ("no_table: the hold model was not used (its inputs are measured over a table)"
                          + (f"; min_hold {cfg.min_hold} not applied" if cfg.min_hold else ""))
            hm, cfg = None, dataclasses.replace(cfg, min_hold=None)
        if hm is not None:
            st["hold_model"] = self.hold_source
        ranked = pp.finish(c.grasps, c.capture, c.points, self.gripper, cfg, c.T_world_camera, features, st, hm)
        g = ranked.grasps
        st["kept"] = len(g)
        st["objects_with_grasps"] = int(len(np.unique(g.object_ids)))
        cap = c.capture
        if cap.num_objects == 0:
            st["reason"] = ("no object found standing on the support plane; for one segmented object without a "
                            "table pass --no-table (its frame z up, or --extrinsics)")
        elif st.get("hold_dropped") and not len(g):
            st["reason"] = f"every grasp's hold probability was below min_hold {self.config.min_hold}"
        elif c.network_grasps and not len(g):
            st["reason"] = ("every grasp collided with the observed cloud, had too few points between the fingers, "
                            "or closed on no object")
        st["seconds"] = round(time.perf_counter() - c.started, 3)
        return Detections(g.transform(invert_pose(c.T_world_input)), c.T_world_input, cap, st, ranked.rank_keys,
                          ranked.hold_probabilities)

    def _network(self, cap: PreparedCapture, thr: float, seed: int, precision: Precision,
                 num_centers: int | None, st: dict, virtual_table: bool = False) -> list[NetworkPass]:
        """The network on every tile (moved to the origin) and view, ``self.batch`` passes per batched
        forward pass, grasps scoring above ``thr``; each pass's grasps and pose. Pass ``j`` of tile ``i`` is seeded
        ``seed + i * views + j`` (as when each pass was its own call: the same grasps).

        ``virtual_table``: the network was trained on objects standing on a table; a segmented object
        (``no_table``) gets a grid of table points at z = 0 around it, in the network's input only
        (the view rule then skips the table rule: there is no observed table to collide with)."""
        model = self.model
        use_rgb = model.config.use_rgb
        clouds, colors, seeds, poses, groups = [], [], [], [], []
        for i, tile in enumerate(cap.tiles):
            xyz = cap.points[tile.index].copy()
            objects = np.maximum(cap.labels[tile.index], 0)  # the object id of each point, 0 elsewhere
            xyz[:, :2] -= tile.center_xy
            rgb = None
            if use_rgb:
                rgb = cap.colors[tile.index] if cap.colors is not None else np.full_like(xyz, 0.5)
            if virtual_table:
                table = _table_grid(xyz, self.capture.voxel_size)
                xyz = np.concatenate([xyz, table])
                if rgb is not None:
                    rgb = np.concatenate([rgb, np.full_like(table, 0.5)])
                objects = np.concatenate([objects, np.zeros(len(table), dtype=objects.dtype)])
            for j in range(self.views):
                a = 2 * np.pi * j / self.views  # the tile turned about the table normal: another azimuth
                R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
                T = np.eye(4)
                T[:3, :3] = R.T
                T[:2, 3] = tile.center_xy
                clouds.append(xyz @ R.T)
                colors.append(rgb)
                seeds.append(seed + i * self.views + j)
                poses.append(T)
                groups.append(objects)
        out, per_pass = [], []
        t = time.perf_counter()
        for b in range(0, len(clouds), self.batch):
            sl = slice(b, b + self.batch)
            with precision.autocast():
                dets = model.detect_batch(clouds[sl], colors[sl] if use_rgb else None, num_centers, seeds[sl], thr,
                                          groups[sl] if self.object_fallback is not None else None,
                                          self.object_fallback)
            for (gs, stages), T in zip(dets, poses[sl]):
                out.append(NetworkPass(gs, T))
                per_pass.append({k: v for k, v in stages.items() if k != "input_points"})
        st["network"] = per_pass
        st["network_passes"] = len(clouds)
        st["network_batches"] = -(-len(clouds) // self.batch)
        st["seconds_network"] = round(time.perf_counter() - t, 3)
        st["precision"] = precision.to_dict()
        if use_rgb and cap.colors is None:
            st["colors"] = "none given: neutral grey used"
        return out
