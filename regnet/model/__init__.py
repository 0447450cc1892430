"""The REGNet network: backbone, Score / Grasp Region / Refine networks, losses, targets."""

from .config import VARIANTS, ModelConfig, SAConfig, Variant
from .network import Detection, RegNet, RegNetOutput, prepare_cloud
from .targets import SceneTargets

__all__ = ["VARIANTS", "Detection", "ModelConfig", "RegNet", "RegNetOutput", "SAConfig", "SceneTargets", "Variant",
           "prepare_cloud"]
