"""The statistics of a trials report: the Wilson score interval of a success rate, McNemar's exact
test on paired doors, and the grouping of stop causes by their text."""

from __future__ import annotations

import math
import re

__all__ = ["Z_95", "wilson_interval", "mcnemar_exact_p", "cause_group", "cause_table"]

Z_95 = 1.959963984540054  # two-sided 95 % normal quantile


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval (lo, hi) of a binomial proportion; (0, 1) when n = 0."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # at p = 0 or 1 the bound is exactly 0 or 1 (the formula leaves a rounding error)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pair counts (a binomial test of
    ``only_a`` against Bin(only_a + only_b, 1/2)); 1 when there are none."""
    if only_a < 0 or only_b < 0:
        raise ValueError(f"mcnemar_exact_p: counts must be >= 0, got {only_a}, {only_b}")
    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return float(min(1.0, 2.0 * tail))


_PARENTHESES = re.compile(r"\s*\([^()]*\)")
_NUMBER = re.compile(r"(?<![A-Za-z_\d.])[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?:/\d+)?\s*(?:°|%|mm|cm|m/s|m|N·m|N|s|rad|deg)?(?![A-Za-z])")
_DANGLING = re.compile(r"\s+(?:for|by|at|to|of|from|in|than|over)$")


def cause_group(cause: str) -> str:
    """The cause without its numbers and the details in parentheses, so that stops of one kind
    count together: "hand force over the limit (93 N > 80 N)" -> "hand force over the limit",
    "robot touched the wall (link3)" -> "robot touched the wall"; an exception by its type."""
    text = str(cause).strip()
    if text.startswith("exception:"):
        parts = [p.strip() for p in text.split(":")]
        return "exception: " + (parts[1] if len(parts) > 1 and parts[1] else "unknown")
    previous = None
    while previous != text:  # nested parentheses, innermost first
        previous, text = text, _PARENTHESES.sub("", text)
    text = _NUMBER.sub("", text)
    text = re.sub(r"\s+", " ", text).strip(" :,;.-")
    text = _DANGLING.sub("", text)
    return text


def cause_table(texts: list[tuple[str, int]], n: int) -> list[dict]:
    """[(cause text, door index)] -> rows {cause, count, share, example, example_index}, most first."""
    rows: dict[str, dict] = {}
    for text, index in texts:
        group = cause_group(text)
        row = rows.setdefault(group, {"cause": group, "count": 0, "example": text, "example_index": index})
        row["count"] += 1
    out = sorted(rows.values(), key=lambda r: (-r["count"], r["cause"]))
    for r in out:
        r["share"] = r["count"] / n if n else 0.0
    return out
