"""The LEF reference model in PyTorch: modules, losses, targets and training. The configs (`config`,
`train_config`) import without torch; `LEF` loads torch when first named."""

from .config import ModelConfig, default_config, paper_config, variant_config

__all__ = ["LEF", "ModelConfig", "default_config", "paper_config", "variant_config"]


def __getattr__(name: str):
    if name == "LEF":
        from .model import LEF

        return LEF
    raise AttributeError(f"module 'lef_model' has no attribute {name!r}")
