"""The names of the figures' error bars, light enough to list at argument parsing (no numpy, no scipy)."""

from __future__ import annotations

ERROR_BARS = ("std", "ci", "var")
"""``--error-bars``: one standard deviation, the mean's 95% t interval, or the variance (the paper's)."""
