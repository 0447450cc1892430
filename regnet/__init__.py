"""regnet: CPU-first REGNet grasp detection (Zhao et al., ICRA 2021).

Top-level API: :class:`RegNet` (the network), :class:`ModelConfig`,
:class:`GripperConfig`, :class:`GraspSet`, and the kernels in :mod:`regnet.ops`.
"""

from __future__ import annotations

__version__ = "0.1.0"

from . import ops  # noqa: F401  (registers torch.ops.regnet.*)
from .checkpoint import load_checkpoint, save_checkpoint
from .geometry import GraspSet, GripperConfig
from .model import ModelConfig, RegNet, SceneTargets



def __getattr__(name: str):
    # lazy, so that `python -m regnet.infer` does not import regnet.infer twice
    if name == "GraspDetector":
        from .detector import GraspDetector

        return GraspDetector
    raise AttributeError(f"module 'regnet' has no attribute {name!r}")


__all__ = [
    "GraspDetector",
    "GraspSet",
    "GripperConfig",
    "ModelConfig",
    "RegNet",
    "SceneTargets",
    "load_checkpoint",
    "ops",
    "save_checkpoint",
    "__version__",
]
