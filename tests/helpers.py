"""Test helpers: skip-unless-GPU and friends."""

from __future__ import annotations

import pytest
import torch

requires_gpu = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
