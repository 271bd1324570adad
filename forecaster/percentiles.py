"""Percentile summaries of samples (latencies, batch sizes): one definition for the project.

The service's ``stats`` reply, the benchmarks, the soak and the demo all summarise samples
as ``p50``/``p90``/``p99`` (numpy's default linear interpolation) and ``max``, rounded for
their JSON; this is that summary.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

QUANTILES: tuple[int, ...] = (50, 90, 99)


def summarize(
    values: Iterable[float] | np.ndarray,
    quantiles: Sequence[int] = QUANTILES,
    *,
    digits: int | None = 3,
    suffix: str = "",
    with_max: bool = True,
) -> dict[str, float | None]:
    """``{"p50<suffix>": ..., ..., "max<suffix>": ...}`` of the finite ``values``.

    Args:
        values: the samples; NaN and infinities are left out.
        quantiles: percentiles to report, 0-100.
        digits: decimals to round to; None keeps full precision.
        suffix: appended to every key (e.g. ``"_ms"``).
        with_max: also report the largest value.

    Returns:
        One entry per percentile (and ``max``); every entry None when no value is finite.
    """
    data = np.asarray(values if isinstance(values, np.ndarray) else list(values), np.float64)
    data = data[np.isfinite(data)]
    keys = [f"p{q}{suffix}" for q in quantiles] + ([f"max{suffix}"] if with_max else [])
    if not data.size:
        return dict.fromkeys(keys)
    points = [*np.percentile(data, list(quantiles))] + ([data.max()] if with_max else [])
    return {
        key: float(value) if digits is None else round(float(value), digits)
        for key, value in zip(keys, points, strict=True)
    }
