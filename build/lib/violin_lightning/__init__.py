"""violin_lightning: audio-to-motion generation for violin performance."""

__version__ = "0.1.0"
