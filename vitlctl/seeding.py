"""Random streams: one reproducible, independent Generator per component, from the run's seed."""

from __future__ import annotations

import zlib

import numpy as np


def component_rng(seed: int, name: str) -> np.random.Generator:
    """The stream of component ``name`` in a run seeded ``seed`` (stable across processes)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])
