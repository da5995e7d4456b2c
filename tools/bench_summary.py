"""Summary arithmetic shared by the comparison scripts (`ort_conv_compare.py`,
`ort_model_compare.py`): best / worst / spread over rounds and ratios, where a measurement
that could not run (a forced kernel path this CPU lacks, a configuration that failed) is
`None` and prints as such instead of dividing by zero. Pure Python, no dependencies, tested
by `test_bench_summary.py` (run by `tests/tools_scripts.rs`).
"""

UNAVAILABLE = "not available on this CPU"


def measured(values):
    """The values of a series that were measured (not `None`, finite and > 0)."""
    return [v for v in values if v is not None and v == v and v > 0.0]


def best(values, higher_is_better=True):
    """The best measured value of a series, or `None` when nothing was measured."""
    m = measured(values)
    if not m:
        return None
    return max(m) if higher_is_better else min(m)


def spread(values, higher_is_better=True, unit="", why=UNAVAILABLE):
    """`best X  worst Y  spread Z %` over the measured values, or `why` when there are none."""
    m = measured(values)
    if not m:
        return why
    b = max(m) if higher_is_better else min(m)
    w = min(m) if higher_is_better else max(m)
    return f"best {b:7.3f}{unit}  worst {w:7.3f}{unit}  spread {100.0 * abs(b - w) / b:4.1f} %"


def ratio(num, den):
    """`num / den`, or `None` when either is missing or `den` is not positive."""
    if num is None or den is None or not den > 0.0 or num != num:
        return None
    return num / den


def fmt_ratio(r, digits=2):
    """A ratio as text (`1.41x`), `n/a` when it could not be computed."""
    return "n/a" if r is None else f"{r:.{digits}f}x"


def fastest(named, higher_is_better=True):
    """The key of the best measured entry of `{key: value or None}`, or `None`."""
    keys = [k for k, v in named.items() if measured([v])]
    if not keys:
        return None
    pick = max if higher_is_better else min
    return pick(keys, key=lambda k: named[k])


def table(header, rows):
    """A plain-text table: `header` and `rows` are lists of cells (any value; `None` -> `-`)."""
    cells = [[("-" if c is None else str(c)) for c in r] for r in [header] + rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = []
    for n, r in enumerate(cells):
        lines.append("  ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i])
                               for i, c in enumerate(r)).rstrip())
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)
