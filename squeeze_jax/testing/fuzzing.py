"""How many examples a Hypothesis test draws: its CI count, or 16 times that under the
"thorough" profile (``HYPOTHESIS_PROFILE=thorough``, see tests/conftest.py)."""

from __future__ import annotations

import os

FUZZ_SCALE = 16 if os.environ.get("HYPOTHESIS_PROFILE") == "thorough" else 1


def fuzz_examples(n: int) -> int:
    """``max_examples`` for a Hypothesis test whose CI count is ``n``."""
    return n * FUZZ_SCALE
