"""The REGNet network: backbone, Score / Grasp Region / Refine networks, losses, targets."""

from .config import VARIANTS, ModelConfig, SAConfig
from .network import RegNet, RegNetOutput, prepare_cloud
from .targets import SceneTargets

__all__ = ["VARIANTS", "ModelConfig", "RegNet", "RegNetOutput", "SAConfig", "SceneTargets", "prepare_cloud"]
