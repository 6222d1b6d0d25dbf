"""The LEF reference model in PyTorch: modules, losses, targets and training."""

from .config import ModelConfig, default_config, paper_config, variant_config
from .model import LEF

__all__ = ["LEF", "ModelConfig", "default_config", "paper_config", "variant_config"]
