"""The JSON document of detected grasps (``regnet-infer --output x.json``, ``regnet-serve``, ``--bag``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..geometry.grasp_set import GraspSet
    from ..geometry.gripper import GripperConfig


def grasps_json(gs: GraspSet, gripper: GripperConfig, stages: dict, rank_keys=None, hold_probabilities=None) -> dict:
    """The JSON document of ``--output x.json``: grasps grouped by object, best first; each with its
    ``score`` (the network's P(y=1)), where ``rank_keys`` are given its ``rank_key`` (the selection's key,
    :attr:`regnet.pipeline.detector.Detections.rank_keys`), and where a hold model ran its
    ``hold_probability`` (:attr:`~regnet.pipeline.detector.Detections.hold_probabilities`)."""
    from .frame import ros_pose

    objects: dict[str, list] = {}
    position, quaternion = ros_pose(gs.poses)
    for i in range(len(gs)):
        item = {"pose": gs.poses[i].tolist(), "position": position[i].tolist(),
                "quaternion_xyzw": quaternion[i].tolist(), "width": float(gs.widths[i]), "score": float(gs.scores[i])}
        if rank_keys is not None:
            item["rank_key"] = float(rank_keys[i])
        if hold_probabilities is not None:
            item["hold_probability"] = float(hold_probabilities[i])
        objects.setdefault(str(int(gs.object_ids[i])), []).append(item)
    return {"frame": "input (T_input_grasp, origin at the finger base; position + quaternion_xyzw: the same pose "
                     "as a ROS geometry_msgs/Pose)", "objects": objects,
            "num_grasps": len(gs), "gripper": gripper.to_dict(), "stages": stages}
