"""Report tables: the one writer of Markdown tables (and their plain-text twin) in the package,
and the localizer comparison's tables (kernel x efficiency, noise models) that the
``compare`` and closed-loop reports print.

Every report, summary and benchmark renders its tables here, so a value looks the same
everywhere: a missing or non-finite number is :data:`MISSING` (``n/a``), an integer is written
as one, a float with ``digits`` decimals, a string as it is (pre-formatted cells such as
``"2.31 / 4.10 m"`` pass through).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from gnss_outliers.estimation import registry
from gnss_outliers.features.lazy import lazy_module

np = lazy_module("numpy")
pd = lazy_module("pandas")

MISSING = "n/a"
#: the paper's symmetric M-estimators, then the one-sided Cauchy rows (the kernel table)
MESTIMATORS = registry.MESTIMATOR_VARIANTS
KERNEL_ROWS = MESTIMATORS + registry.ONE_SIDED_VARIANTS


def cell(value, digits: int = 2) -> str:
    """One table cell (see the module docstring)."""
    if value is None:
        return MISSING
    if isinstance(value, str):
        return value
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return str(bool(value))
    if hasattr(value, "item") and not isinstance(value, (int, float)):  # a numpy scalar
        value = value.item()
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else MISSING
    return str(value)


def _rows(table, columns: Sequence[str] | None) -> tuple[list[str], list[list]]:
    if isinstance(table, pd.DataFrame):
        cols = [str(c) for c in table.columns]
        return cols, [list(r) for r in table.itertuples(index=False, name=None)]
    if columns is None:
        raise ValueError("rows without a DataFrame need their column names")
    return [str(c) for c in columns], [list(r) for r in table]


def markdown_header(columns: Sequence[str]) -> str:
    """The header and rule lines of a Markdown table (a table streamed row by row, as a
    benchmark prints it, is this and then :func:`markdown_row` per row)."""
    return "| " + " | ".join(map(str, columns)) + " |\n" + "|" + "---|" * len(columns)


def markdown_row(values: Sequence, digits: int = 2) -> str:
    """One Markdown table row."""
    return "| " + " | ".join(cell(v, digits) for v in values) + " |"


def markdown_table(table, columns: Sequence[str] | None = None, digits: int = 2) -> str:
    """A Markdown table of a DataFrame, or of ``rows`` (an iterable of sequences) under
    ``columns``."""
    cols, rows = _rows(table, columns)
    return "\n".join([markdown_header(cols), *(markdown_row(r, digits) for r in rows)])


def text_table(table, columns: Sequence[str] | None = None, digits: int = 2) -> str:
    """The same table as aligned plain text (first column left, the others right)."""
    cols, rows = _rows(table, columns)
    cells = [cols] + [[cell(v, digits) for v in r] for r in rows]
    w = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    out = []
    for j, row in enumerate(cells):
        out.append("  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i])
                             for i, c in enumerate(row)))
        if j == 0:
            out.append("  ".join("-" * x for x in w))
    return "\n".join(out)


# --------------------------------------------------------------------------- the localizer tables

def kernel_table(results: list[dict], dataset: str) -> pd.DataFrame:
    """Efficiency x kernel rows, one column per sequence plus 'overall' (mean 2-D error of
    the run's mode) and, for online runs that also solved in batch, 'batch_overall'."""
    rows = []
    for r in results:
        if r["dataset"] != dataset or r["variant"] not in KERNEL_ROWS or r.get("strategy"):
            continue
        spec = registry.parse_variant(r["variant"])
        kernel, eff = spec.kernel, spec.efficiency
        row = {"efficiency_pct": int(eff), "kernel": kernel}
        seqs = r.get("sequences") or {}
        pre = "online_" if r["mode"] == "online" else ""
        for name, block in seqs.items():
            if name != "overall":
                row[name] = block.get(pre + "err2d_mean_m")
        overall = seqs.get("overall") or {}
        row["overall"] = overall.get(pre + "err2d_mean_m")
        if pre and "err2d_mean_m" in overall:
            row["batch_overall"] = overall["err2d_mean_m"]
        rows.append(row)
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    order = {k: i for i, k in enumerate(registry.KERNEL_NAMES)}
    df = df.sort_values(["efficiency_pct", "kernel"], ascending=[False, True],
                        key=lambda s: s.map(order) if s.name == "kernel" else s)
    return df.astype({c: float for c in df.columns if c not in ("kernel", "efficiency_pct")})


def best_mestimator(results: list[dict], dataset: str | None = None,
                    names: tuple[str, ...] = MESTIMATORS) -> str | None:
    """The variant of ``names`` (default: the symmetric M-estimators) with the lowest overall
    mean 2-D error (diverging runs and NaN lose); over all datasets (mean of per-dataset
    errors) when ``dataset`` is None."""
    best = {}
    for r in results:
        if r["variant"] in names and not r.get("strategy") and (
                dataset is None or r["dataset"] == dataset):
            e = (r.get("row") or {}).get("err2d_mean_m")
            e = float("inf") if e is None or not math.isfinite(e) else e
            best.setdefault(r["variant"], []).append(e)
    if not best:
        return None
    return min(best, key=lambda v: (np.mean(best[v]), v))


def best_per_kernel(results: list[dict], dataset: str | None = None) -> dict[str, str]:
    """{kernel: its best efficiency's variant name} by overall mean 2-D error."""
    out = {}
    for k in registry.KERNEL_NAMES:
        sub = [r for r in results if r["variant"] in registry.NOISE_VARIANTS
               and registry.NOISE_VARIANTS[r["variant"]].kernel == k]
        b = best_mestimator(sub, dataset, KERNEL_ROWS)
        if b:
            out[k] = b
    return out


def noise_table(results: list[dict], dataset: str) -> pd.DataFrame:
    best = best_mestimator(results, dataset)
    best_one_sided = best_mestimator(results, dataset, registry.ONE_SIDED_VARIANTS)
    rows = []
    for name in ("gaussian", best, best_one_sided, *registry.MIXTURE_VARIANTS):
        if name is None:
            continue
        hit = [r for r in results if r["dataset"] == dataset and r["variant"] == name
               and not r.get("strategy")]
        if not hit:
            continue
        row = hit[0]["row"]
        label = (f"M-estimator ({name})" if name == best else
                 f"one-sided M-estimator ({name})" if name == best_one_sided else name)
        out = {"noise_model": label, "err2d_mean_m": row["err2d_mean_m"],
               "err2d_std_m": row["err2d_std_m"], "ms_mean": row["solve_ms_mean"],
               "ms_std": row["solve_ms_std"], "diverged_epochs": row["diverged_epochs"]}
        overall = (hit[0].get("sequences") or {}).get("overall") or {}
        if hit[0]["mode"] == "online" and "err2d_mean_m" in overall:
            out["batch_err2d_mean_m"] = overall["err2d_mean_m"]
            out["batch_err2d_std_m"] = overall["err2d_std_m"]
        rows.append(out)
    return pd.DataFrame(rows)
