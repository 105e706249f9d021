"""CF-1.10 metadata of results files: every variable and coordinate carries ``long_name`` and ``units`` ("1"
when dimensionless), or ``flag_values``/``flag_meanings`` when it holds status codes.
"""

from __future__ import annotations

import re
from typing import Mapping

import numpy as np

__all__ = ["CONVENTIONS", "flag_attrs", "bool_attrs", "meaning_token", "missing_attributes"]

CONVENTIONS = "CF-1.10"


def meaning_token(text: str) -> str:
    """A CF ``flag_meanings`` word of a reason text: its part before the first ``:`` or ``(``, in lower case,
    runs of other characters than letters and digits as ``_``."""
    head = re.split(r"[:(]", text, maxsplit=1)[0]
    return re.sub(r"[^0-9a-zA-Z]+", "_", head).strip("_").lower()


def flag_attrs(long_name: str, codes: Mapping[int, str], dtype=np.int32) -> dict:
    """Attributes of a status-code variable: ``flag_values`` (the codes) and ``flag_meanings`` (one word per code,
    :func:`meaning_token` of each text), the texts themselves in ``comment``."""
    keys = sorted(codes)
    return {"long_name": long_name, "flag_values": np.array(keys, dtype=dtype),
            "flag_meanings": " ".join(meaning_token(codes[k]) for k in keys),
            "comment": "; ".join(f"{k}: {codes[k]}" for k in keys)}


def bool_attrs(long_name: str, false_meaning: str, true_meaning: str) -> dict:
    """Attributes of a bool variable (stored as int8): ``flag_values`` [0, 1] with the two meanings."""
    return {"long_name": long_name, "flag_values": np.array([0, 1], dtype=np.int8),
            "flag_meanings": f"{meaning_token(false_meaning)} {meaning_token(true_meaning)}"}


def missing_attributes(ds) -> list[str]:
    """The variables and coordinates of ``ds`` that lack ``long_name``, or lack both ``units`` and the pair
    ``flag_values``/``flag_meanings``; empty when the Dataset is complete."""
    bad = []
    for name, var in ds.variables.items():
        a = var.attrs
        flags = "flag_values" in a and "flag_meanings" in a
        if "long_name" not in a or not ("units" in a or flags):
            bad.append(str(name))
    return bad
