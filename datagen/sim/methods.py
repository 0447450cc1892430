"""The methods a clutter-removal round runs (:mod:`datagen.sim.clutter`): a depth image in, grasps out.

A **method** is any callable ``method(depth, intrinsics, rgb, gripper) -> grasps``: ``depth`` ``(H, W)``
float32 metres (0 = no reading), ``intrinsics`` ``(fx, fy, cx, cy)``, ``rgb`` ``(H, W, 3)`` uint8, and the
grasps best first in the camera frame (OpenCV axes) as a :class:`~regnet.geometry.GraspSet` or an
``(n, 4, 4)`` array of ``T_camera_grasp`` (origin at the finger base, x approach, y closing axis).
Built in (:func:`make_method`): ``regnet`` (``GraspDetector`` with its defaults), ``baseline`` (the
sample-and-evaluate detector through the same post-processing), ``random`` (a random grasp on a random
object point, no check: the lower bound), and ``module:function`` for a user's detector.
:func:`method_poses` checks what a method returned.
"""

from __future__ import annotations

import importlib
import zlib
from typing import Callable

import numpy as np

from regnet.core.defaults import DEFAULT_MIN_HOLD
from regnet.geometry import GraspSet, GripperConfig
from regnet.geometry.frames import check_rotation

__all__ = ["METHODS", "Method", "MethodError", "baseline_method", "depth_cloud", "make_method", "method_poses",
           "random_method", "regnet_method"]


# ------------------------------------------------------------------------------ methods
Method = Callable[[np.ndarray, tuple, np.ndarray, GripperConfig], "GraspSet | np.ndarray"]


def depth_cloud(depth: np.ndarray, intrinsics, rgb: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The camera-frame cloud of a depth image and its colours, as ``regnet-infer --depth --rgb`` makes them
    (:func:`regnet.io.frame.capture_from_depth`)."""
    from regnet.io.frame import capture_from_depth

    cap = capture_from_depth(depth, intrinsics, rgb)
    return cap.points, cap.colors


def regnet_method(weights: str | None = None, hold="auto", min_hold: float | None = DEFAULT_MIN_HOLD,
                  gripper: GripperConfig | None = None, any_gripper: bool = False,
                  max_torque: float | None = None) -> Method:
    """regnet's ``GraspDetector`` with its defaults (the shipped weights unless ``weights``; the hold model
    ``hold`` as :meth:`~regnet.pipeline.detector.GraspDetector.from_pretrained` takes it, by default the HoldNet
    beside the weights, and where one runs the floor ``min_hold``; its proposals checked with ``gripper``, by
    default the weights' hand; ``max_torque``: the selection's torque check, off by default), as a user runs it
    on a depth image: the cloud in the camera frame, grasps back in it."""
    from regnet.pipeline.config import DetectorConfig
    from regnet.pipeline.detector import GraspDetector

    # the floor as a setting of the config: it applies where a hold model runs (a keyword would demand one)
    det = GraspDetector.from_pretrained(weights, hold=hold, config=DetectorConfig(min_hold=min_hold, max_torque=max_torque),
                                        gripper=gripper,
                                        any_gripper=any_gripper)

    def predict(depth, intrinsics, rgb, gripper):
        pts, cols = depth_cloud(depth, intrinsics, rgb)
        return det(pts, cols).grasps

    predict.gripper = det.gripper
    return predict


def _capture(depth, intrinsics, rgb):
    """The capture stages regnet uses (support plane, objects), for the non-learned methods."""
    from regnet.pipeline.capture import prepare_capture
    from regnet.core.inputs import InputError

    pts, cols = depth_cloud(depth, intrinsics, rgb)
    try:
        return prepare_capture(pts, cols)
    except InputError:
        return None


def baseline_method(seed: int = 0) -> Method:
    """The sample-and-evaluate baseline (:func:`regnet.eval.baselines.sample_and_evaluate`) on the capture's kept
    points in the support plane's frame, through the same post-processing as regnet's grasps and as
    ``regnet-evaluate --baseline``'s (:func:`regnet.eval.protocol.postprocessed`: objects, the view rule, the
    tiers, selection, per-object NMS, the full-resolution hand check)."""
    from regnet.core.inputs import InputError
    from regnet.eval.baselines import sample_and_evaluate
    from regnet.eval.protocol import postprocessed

    detectors: dict = {}

    def predict(depth, intrinsics, rgb, gripper):
        if gripper not in detectors:
            detectors[gripper] = postprocessed(lambda pts, col: sample_and_evaluate(pts, gripper, seed=seed), gripper,
                                               world_frame=True)
        pts, cols = depth_cloud(depth, intrinsics, rgb)
        try:
            return detectors[gripper](pts, cols).grasps
        except InputError:  # no support plane found: nothing to grasp (as regnet's capture stage says)
            return GraspSet.empty(gripper)

    return predict


def random_method(seed: int = 0) -> Method:
    """The lower bound: the closing centre on a random object point of the capture, the approach drawn
    within 60 degrees of straight down, a random roll; no check of any kind."""
    from regnet.geometry.frames import invert_pose

    def predict(depth, intrinsics, rgb, gripper):
        rng = np.random.default_rng([seed, zlib.crc32(np.ascontiguousarray(depth).tobytes())])  # the same per image
        cap = _capture(depth, intrinsics, rgb)
        if cap is None or cap.num_objects == 0:
            return GraspSet.empty(gripper)
        obj = np.flatnonzero(cap.labels > 0)
        c = cap.points[rng.choice(obj)]
        tilt, az, roll = np.arccos(rng.uniform(0.5, 1.0)), rng.uniform(0, 2 * np.pi), rng.uniform(0, np.pi)
        a = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
        t = np.cross(a, [1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.cross(a, [0.0, 1.0, 0.0])
        t /= np.linalg.norm(t)
        y = np.cos(roll) * t + np.sin(roll) * np.cross(a, t)
        T = np.eye(4)
        T[:3, :3] = np.stack([a, y, np.cross(a, y)], axis=1)
        T[:3, 3] = c - a * gripper.closing_center_offset
        return GraspSet.from_poses(T[None], gripper=gripper).transform(invert_pose(cap.T_world_input))

    return predict


METHODS: dict[str, Callable[..., Method]] = {
    "regnet": lambda weights, seed, **options: regnet_method(weights, **options),
    "baseline": lambda weights, seed, **options: baseline_method(seed),
    "random": lambda weights, seed, **options: random_method(seed),
}
"""Built-in methods by name: ``(weights, seed, **options) -> Method``; the options (``hold``, ``min_hold``,
``gripper``, ``any_gripper``, ``max_torque``: :func:`regnet_method`'s) are regnet's only."""


def make_method(spec: str, weights: str | None = None, seed: int = 0, hold="auto",
                min_hold: float | None = DEFAULT_MIN_HOLD, gripper: GripperConfig | None = None,
                any_gripper: bool = False, max_torque: float | None = None) -> Method:
    """A method by name (:data:`METHODS`) or ``module:function`` (imported; the function is the method);
    ``hold``, ``min_hold``: regnet's hold model ("auto": the HoldNet beside its weights where there is one; True:
    the hold model beside them; a path; False: none) and the floor on its probability; ``gripper``: the hand
    regnet checks its proposals with (the world's; None: the weights'); ``max_torque``: regnet's torque check
    (:attr:`~regnet.pipeline.config.DetectorConfig.max_torque`). Raises ValueError naming what is wrong."""
    if spec in METHODS:
        return METHODS[spec](weights, seed, hold=hold, min_hold=min_hold, gripper=gripper, any_gripper=any_gripper,
                             max_torque=max_torque)
    if ":" not in spec:
        raise ValueError(f"--method {spec}: not one of {', '.join(sorted(METHODS))} or module:function")
    mod, _, fn = spec.partition(":")
    try:
        f = getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"--method {spec}: cannot import it ({e})") from None
    if not callable(f):
        raise ValueError(f"--method {spec}: {fn} is not callable")
    return f


class MethodError(ValueError):
    """A method returned something that is not grasps (the message says what)."""


def method_poses(grasps) -> np.ndarray:
    """``(n, 4, 4)`` poses of a method's output (a GraspSet or an array of rigid transforms); :class:`MethodError`
    on anything else: not numbers, another shape, NaN or infinite values, a rotation part that is scaled,
    sheared or reflected (:func:`regnet.geometry.frames.check_rotation`), a last row other than (0, 0, 0, 1)."""
    if isinstance(grasps, GraspSet):
        return grasps.poses
    if grasps is None or isinstance(grasps, (str, bytes)):
        raise MethodError(f"the method returned {type(grasps).__name__}; expected a GraspSet or (n, 4, 4) poses")
    try:
        poses = np.asarray(grasps, np.float64)
    except (TypeError, ValueError) as e:
        raise MethodError(f"the method returned {type(grasps).__name__} that is not an array of numbers ({e})") from None
    if poses.size == 0:
        return np.zeros((0, 4, 4))
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not np.isfinite(poses).all():
        what = "NaN or infinite values" if poses.ndim == 3 and poses.shape[1:] == (4, 4) else f"an array of shape {poses.shape}"
        raise MethodError(f"the method returned {what}; expected (n, 4, 4) finite poses")
    try:
        check_rotation(poses[:, :3, :3], "their rotations")  # the project's tolerance (ORTHONORMAL_TOL)
    except ValueError as e:
        raise MethodError(f"the method returned poses that are not rigid transforms: {e}") from None
    bad = np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > 1e-9
    if bad.any():
        raise MethodError(f"the method returned poses that are not rigid transforms: {int(bad.sum())} have a last row "
                          f"other than 0 0 0 1 (the first: pose {int(np.flatnonzero(bad)[0])})")
    return poses
