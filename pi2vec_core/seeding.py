"""Seeded construction of models that initialise from torch's global RNG (torchvision, timm, open_clip).

The global RNG is shared by every thread of a process: two encoders built at once from the
same seed would interleave their draws and get different weights. One lock makes each
construction see only its own seed.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TypeVar

import torch

T = TypeVar("T")
_GLOBAL_RNG_LOCK = threading.Lock()


def seeded(seed: int, build: Callable[[], T]) -> T:
    """``build()`` with torch's global RNG seeded to ``seed``, restored afterwards, under a lock."""
    with _GLOBAL_RNG_LOCK, torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()
