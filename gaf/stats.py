"""Statistics of success rates over paired rollouts: Wilson intervals, McNemar's and Fisher's exact tests.

A rollout result is a dict with ``successes`` (one bool per episode) and ``seeds`` (the episode's seed, in
the same order), as :func:`gaf.rollouts.read_eval_successes` and :func:`gaf.rollouts.reference_rollouts`
return. Used by ``scripts/reproduce.py`` and ``scripts/eval_rollouts.py``.
"""

from __future__ import annotations

import math
from typing import Any


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` (fractions in [0, 1]) of ``k`` successes in ``n`` trials.

    ``z`` = 1.96 gives the 95 % interval. ``n`` = 0 gives (0, 1).
    """
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value: ``b``, ``c`` discordant pairs (only A, only B succeeded).

    Under the null each discordant pair goes either way with probability 1/2, so the p-value is twice
    the binomial tail ``P(X <= min(b, c))`` for ``X ~ Bin(b + c, 1/2)``, capped at 1 (1 with no pair).
    """
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2**n
    return min(1.0, 2 * tail)


def fisher_exact(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided Fisher exact p-value of ``k1``/``n1`` against ``k2``/``n2`` successes (unpaired).

    Sums the hypergeometric probabilities of every table with the same margins that is no more likely
    than the observed one (relative tolerance 1e-7, as scipy).
    """
    k, n = k1 + k2, n1 + n2
    lo, hi = max(0, k - n2), min(k, n1)
    probs = {x: math.comb(n1, x) * math.comb(n2, k - x) / math.comb(n, k) for x in range(lo, hi + 1)}
    p_obs = probs[k1]
    return min(1.0, sum(q for q in probs.values() if q <= p_obs * (1 + 1e-7)))


def paired_comparison(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Arm ``a`` against arm ``b`` (rollout results: ``successes`` and ``seeds`` lists) on the seeds both ran.

    Returns the paired n, the discordant counts (``a_only``: a succeeded and b failed; ``b_only``), the
    McNemar exact p-value on them, and Fisher's exact p-value on the two arms' totals.
    """
    sa = dict(zip(a.get("seeds") or [], a.get("successes") or [], strict=False))
    sb = dict(zip(b.get("seeds") or [], b.get("successes") or [], strict=False))
    common = [s for s in sa if s in sb]
    a_only = sum(bool(sa[s]) and not sb[s] for s in common)
    b_only = sum(bool(sb[s]) and not sa[s] for s in common)
    ka, na = sum(map(bool, a.get("successes") or [])), len(a.get("successes") or [])
    kb, nb = sum(map(bool, b.get("successes") or [])), len(b.get("successes") or [])
    return {
        "n_paired": len(common),
        "a_only": a_only,
        "b_only": b_only,
        "p_mcnemar": mcnemar_exact(a_only, b_only) if common else None,
        "p_fisher": fisher_exact(ka, na, kb, nb) if na and nb else None,
    }


def format_rate(cell: dict[str, Any] | None) -> str:
    """``k/n (rate %, 95 % CI lo–hi)`` of a rollout result (its ``successes`` list) (– when missing)."""
    if not cell or not cell.get("successes"):
        return "–"
    k, n = sum(map(bool, cell["successes"])), len(cell["successes"])
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} ({100 * k / n:.0f} %, 95 % CI {100 * lo:.0f}–{100 * hi:.0f})"


def format_p(p: float | None) -> str:
    """A p-value with 3 significant digits (– when missing)."""
    return "–" if p is None else f"{p:.3g}"
