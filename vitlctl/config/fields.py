"""Config fields that carry their documentation, unit and valid range.

``fld(default, "doc", unit="kg", gt=0)`` makes a dataclass field whose
metadata the validator (``vitlctl.config.validate``) checks after Hydra has
composed the config, so a bad value fails at start with one line naming the
key.  Type and unknown-key errors are caught earlier by the structured config.
``why`` says where a maximum (``le``/``lt``) comes from; a value above it
reads ``key: must be <= 14400 (<why>), got 1e+08``.
"""

from __future__ import annotations

import copy
from dataclasses import field
from typing import Any


def fld(
    default: Any,
    doc: str,
    *,
    unit: str | None = None,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple | None = None,
    length: int | None = None,
    why: str | None = None,
):
    """A documented, range-checked dataclass field.  Bounds apply element-wise to lists; ``why``, the reason for
    the maximum, is part of its error."""
    meta = {"doc": doc, "unit": unit, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "length": length,
            "why": why}
    if isinstance(default, (list, dict)) or hasattr(default, "__dataclass_fields__"):
        return field(default_factory=lambda d=default: copy.deepcopy(d), metadata=meta)
    return field(default=default, metadata=meta)
