"""How many examples a Hypothesis test draws: its CI count, or 16 times that under the
"thorough" profile (``HYPOTHESIS_PROFILE=thorough``, see conftest.py)."""

from __future__ import annotations

import os

SCALE = 16 if os.environ.get("HYPOTHESIS_PROFILE") == "thorough" else 1


def examples(n: int) -> int:
    return n * SCALE
