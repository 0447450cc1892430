"""regnet: CPU-first REGNet grasp detection (Zhao et al., ICRA 2021)."""

from __future__ import annotations

__version__ = "0.1.0"

from . import ops  # noqa: F401  (registers torch.ops.regnet.*)

__all__ = ["ops", "__version__"]
