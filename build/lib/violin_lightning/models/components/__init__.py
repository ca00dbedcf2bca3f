"""Plain ``nn.Module`` building blocks shared by the LightningModules (A and M)."""

from violin_lightning.models.components.embeddings import (
    TimestepEmbedding,
    sinusoidal_embedding,
    sinusoidal_positions,
)
from violin_lightning.models.components.normalizer import Normalizer
from violin_lightning.models.components.skip_transformer import SkipBlock, SkipTransformer

__all__ = [
    "Normalizer",
    "SkipBlock",
    "SkipTransformer",
    "TimestepEmbedding",
    "sinusoidal_embedding",
    "sinusoidal_positions",
]
