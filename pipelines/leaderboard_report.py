"""The leaderboard's report writers: Markdown and a self-contained HTML page, both from the
board's JSON (``leaderboard.json``), so a report can be rendered again without measuring.

The HTML page needs no network: inline CSS, an inline script that sorts a table when its header
is clicked (numbers numerically, text alphabetically; a second click reverses), and one inline
SVG figure per board (the predictors' mean unseen NLOS F1 beside the oracle on the same cells;
the localizer rows' mean online 2-D error).
"""

from __future__ import annotations

import html
import math

import pandas as pd

from .localize import markdown_table

#: how each column is shown: (heading, decimals); columns not listed are shown as they are
COLUMNS = {
    "predictor": ("predictor", None), "fit_on": ("fit on", None), "kind": ("kind", None),
    "cells_scored": ("cells scored", 0), "cells_seen": ("cells seen", 0),
    "f1": ("NLOS F1", 3), "f1_adaptive": ("F1 adaptive thr.", 3), "pr_auc": ("PR-AUC", 3),
    "ece": ("ECE", 3), "precision": ("precision", 3), "recall": ("recall", 3),
    "rmse_m": ("error RMSE (m)", 2), "n_rows": ("rows", 0), "nlos_fraction": ("NLOS frac.", 3),
    "threshold": ("threshold", 3), "oracle_f1_same_cells": ("oracle F1, same cells", 3),
    "f1_minus_oracle": ("F1 − oracle", 3), "dataset": ("dataset", None),
    "drive": ("drive", None), "status": ("status", None), "note": ("note", None),
    "variant": ("row", None), "model": ("model", None), "base": ("base", None),
    "datasets": ("datasets", 0), "err2d_mean_m": ("online mean 2-D (m)", 2),
    "err2d_p95_m": ("online p95 2-D (m)", 2), "availability": ("availability", 3),
    "ms_per_epoch": ("ms / epoch", 2), "epochs": ("epochs scored", 0),
    "predict_ms_per_epoch": ("of which predictions", 2),
    "gaussian_same_datasets_m": ("gaussian, same datasets (m)", 2),
    "base_same_datasets_m": ("its base, same datasets (m)", 2),
}
PREDICTOR_SUMMARY = ("predictor", "fit_on", "cells_scored", "cells_seen", "f1", "f1_adaptive",
                     "pr_auc", "ece", "precision", "recall", "rmse_m", "n_rows",
                     "oracle_f1_same_cells", "f1_minus_oracle")
PREDICTOR_CELLS = ("predictor", "fit_on", "dataset", "drive", "status", "f1", "f1_adaptive",
                   "pr_auc", "ece", "precision", "recall", "rmse_m", "n_rows", "nlos_fraction",
                   "threshold", "note")
LOCALIZER_SUMMARY = ("variant", "kind", "datasets", "err2d_mean_m", "err2d_p95_m",
                     "availability", "ms_per_epoch", "gaussian_same_datasets_m",
                     "base_same_datasets_m")
LOCALIZER_ROWS = ("dataset", "variant", "kind", "status", "err2d_mean_m", "err2d_p95_m",
                  "availability", "ms_per_epoch", "predict_ms_per_epoch", "epochs", "note")
KIND_COLOURS = {"model": "#1f77b4", "rule": "#ff7f0e", "oracle": "#7f7f7f",
                "variant": "#2ca02c", "closed loop": "#1f77b4", "peer": "#d62728"}


def _cell(value, decimals) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)) and decimals is not None:
        return f"{value:.{decimals}f}" if decimals else f"{int(round(value)):d}"
    return str(value)


def display_frame(records: list[dict], columns) -> pd.DataFrame:
    """``records`` as strings in ``columns`` order under their headings; a cell that was not
    scored shows its status (``seen``) in the score columns."""
    rows = []
    for r in records:
        status = r.get("status", "scored")
        out = {}
        for c in columns:
            head, nd = COLUMNS.get(c, (c, None))
            v = r.get(c)
            if status not in ("scored", None) and c in ("f1", "err2d_mean_m") and v is None:
                out[head] = status
            else:
                out[head] = _cell(v, nd)
        rows.append(out)
    return pd.DataFrame(rows, columns=[COLUMNS.get(c, (c, None))[0] for c in columns])


def _label(r: dict) -> str:
    fit = r.get("fit_on", "")
    return r["predictor"] if fit in ("", "its training data") else f"{r['predictor']} · {fit}"


def f1_matrix(cells: list[dict]) -> pd.DataFrame:
    """Predictors x datasets of NLOS F1 at the predictor's own threshold ("seen" where the
    predictor trained on that drive)."""
    if not cells:
        return pd.DataFrame()
    datasets = sorted({c["dataset"] for c in cells})
    rows: dict[str, dict] = {}
    for c in cells:
        row = rows.setdefault(_label(c), {"predictor": _label(c)})
        row[c["dataset"]] = _cell(c.get("f1"), 3) if c["status"] == "scored" else c["status"]
    return pd.DataFrame(list(rows.values()), columns=["predictor", *datasets]).fillna("")


def error_matrix(rows: list[dict]) -> pd.DataFrame:
    """Localizer rows x datasets of the online mean 2-D error (m)."""
    if not rows:
        return pd.DataFrame()
    datasets = sorted({r["dataset"] for r in rows})
    out: dict[str, dict] = {}
    for r in rows:
        row = out.setdefault(r["variant"], {"row": r["variant"]})
        row[r["dataset"]] = _cell(r.get("err2d_mean_m"), 2) if r["status"] == "scored" \
            else r["status"]
    return pd.DataFrame(list(out.values()), columns=["row", *datasets]).fillna("")


def _models_frame(models: list[dict]) -> pd.DataFrame:
    return pd.DataFrame([{"model": m["model"], "source": m["source"], "kind": m["kind"],
                          "feature set": m["feature_set"],
                          "threshold": _cell(m["decision_threshold"], 3),
                          "trained on": " + ".join(m["train_datasets"]) or "unknown",
                          "drives": ", ".join(m["train_drives"]) or "unknown"}
                         for m in models],
                        columns=["model", "source", "kind", "feature set", "threshold",
                                 "trained on", "drives"])


def report_sections(data: dict) -> list[tuple[str, str, pd.DataFrame]]:
    """``(anchor, heading, table)`` of every table of the report, in order."""
    pb, lb = data.get("predictor_board") or {}, data.get("localizer_board") or {}
    return [
        ("models", "Models on the board", _models_frame(data.get("models") or [])),
        ("predictor-summary", "Predictor board: mean over the cells each predictor never "
         "trained on", display_frame(pb.get("summary") or [], PREDICTOR_SUMMARY)),
        ("predictor-f1", "Predictor board: NLOS F1 per dataset (own threshold)",
         f1_matrix(pb.get("cells") or [])),
        ("predictor-cells", "Predictor board: every cell",
         display_frame(pb.get("cells") or [], PREDICTOR_CELLS)),
        ("localizer-summary", "Localizer board: mean over the datasets each row ran on",
         display_frame(lb.get("summary") or [], LOCALIZER_SUMMARY)),
        ("localizer-errors", "Localizer board: online mean 2-D error (m) per dataset",
         error_matrix(lb.get("rows") or [])),
        ("localizer-rows", "Localizer board: every row",
         display_frame(lb.get("rows") or [], LOCALIZER_ROWS)),
    ]


def _meta_lines(data: dict) -> list[str]:
    return [f"Measured {data.get('created_utc', '?')}, package {data.get('package_version')}, "
            f"revision `{data.get('git_revision', '?')}`, {data.get('wall_s', 0):.0f} s wall; "
            f"{len(data.get('datasets') or {})} datasets, {len(data.get('models') or [])} "
            f"models, {len(data.get('variants') or [])} noise variants."]


EXPLAIN = [
    "A model is scored only on the datasets of drives it never trained on; the others are "
    "shown as `seen`. The rules are fitted on every labelled row of the data their row names: "
    "`other drives` = every labelled dataset of the board on another drive than the cell's; "
    "`as <model>` = that model's own training datasets (scored on its unseen cells only). "
    "`cn0_threshold_oracle` is the C/N0 rule tuned on each dataset's own labels (it needs the "
    "target's labels). Scores at each predictor's own threshold; `F1 adaptive thr.` is the "
    "causal, label-free adaptive threshold over the model's own calibrated predictions.",
    "Localizer rows are online estimates (every epoch sees data up to itself only) through the "
    "localize stage; `ms / epoch` is our solver's time per epoch (a closed loop's adds the "
    "model's online predictions), a peer's is its whole "
    "process's wall time per epoch (start-up and parsing included). Availability: ours, the "
    "epochs not diverged; a peer's, the ground-truth epochs it solved (its error is over "
    "those only). The closed loop is the pre-registered `inflate` strategy on a base chosen on "
    "the model's own training drives.",
]


def markdown_report(data: dict) -> str:
    """The board as Markdown: meta, notes, then every table."""
    lines = ["# Leaderboard", "", *_meta_lines(data), "", *EXPLAIN[:1], "", *EXPLAIN[1:], ""]
    for anchor, heading, df in report_sections(data):
        lines += [f"## {heading}", ""]
        lines += [markdown_table(df) if len(df) else "(none)", ""]
    bases = data.get("closed_loop_bases") or {}
    if bases:
        lines += ["## Closed-loop bases", ""]
        lines += [f"- `{m}`: `{b['base']}` — {b['chosen']}" for m, b in bases.items()]
        lines.append("")
    if data.get("notes"):
        lines += ["## Notes", "", *[f"- {n}" for n in data["notes"]], ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- HTML

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px;color:#222}
h1{font-size:1.5em} h2{font-size:1.15em;margin-top:1.8em}
table.board{border-collapse:collapse;font-size:12.5px;margin:8px 0}
table.board th,table.board td{border:1px solid #ccc;padding:3px 7px;text-align:right;white-space:nowrap}
table.board td:first-child,table.board th:first-child{text-align:left}
table.board th{background:#f0f3f7;cursor:pointer;user-select:none}
table.board th[aria-sort=ascending]::after{content:" \\25B2"}
table.board th[aria-sort=descending]::after{content:" \\25BC"}
table.board tr:nth-child(even) td{background:#fafafa}
td.seen{color:#999;font-style:italic}
p.meta,li{font-size:13px} figure{margin:12px 0} figcaption{font-size:12px;color:#555}
"""

SCRIPT = """
(function(){
  function key(td){
    var t=(td.getAttribute('data-v')!==null)?td.getAttribute('data-v'):td.textContent.trim();
    var n=parseFloat(t);
    return (t!=='' && isFinite(n) && /^[-+]?[0-9.]/.test(t)) ? [0,n] : [1,t.toLowerCase()];
  }
  function cmp(a,b){
    if(a[0]!==b[0]) return a[0]-b[0];
    return a[1]<b[1]?-1:(a[1]>b[1]?1:0);
  }
  function sortBy(th){
    var table=th.closest('table'), body=table.tBodies[0];
    var col=Array.prototype.indexOf.call(th.parentNode.children, th);
    var asc=th.getAttribute('aria-sort')!=='ascending';
    Array.prototype.forEach.call(th.parentNode.children,function(h){h.removeAttribute('aria-sort');});
    th.setAttribute('aria-sort', asc?'ascending':'descending');
    var rows=Array.prototype.slice.call(body.rows);
    rows.sort(function(r1,r2){
      var a=key(r1.cells[col]), b=key(r2.cells[col]);
      // text (seen, -) always after numbers, whichever the direction
      if(a[0]!==b[0]) return a[0]-b[0];
      return asc?cmp(a,b):cmp(b,a);
    });
    rows.forEach(function(r){body.appendChild(r);});
  }
  document.querySelectorAll('table.board thead th').forEach(function(th){
    th.addEventListener('click', function(){ sortBy(th); });
  });
})();
"""


def _html_table(anchor: str, df: pd.DataFrame) -> str:
    if df.empty:
        return "<p>(none)</p>"
    head = "".join(f"<th scope=col>{html.escape(str(c))}</th>" for c in df.columns)
    body = []
    for _, r in df.iterrows():
        tds = []
        for c in df.columns:
            v = str(r[c])
            cls = ' class="seen"' if v in ("seen", "training data unknown", "failed", "–") else ""
            tds.append(f"<td{cls}>{html.escape(v)}</td>")
        body.append("<tr>" + "".join(tds) + "</tr>")
    return (f'<table class="board" id="{anchor}"><thead><tr>{head}</tr></thead>'
            f'<tbody>{"".join(body)}</tbody></table>')


def svg_bars(title: str, items: list[dict], axis: str, decimals: int = 2) -> str:
    """A horizontal bar chart as inline SVG: ``items`` of ``label``, ``value``, ``kind`` (its
    colour) and optionally ``marker`` (a second value drawn as a black tick)."""
    items = [i for i in items if i.get("value") is not None and math.isfinite(i["value"])]
    if not items:
        return f'<svg class="figure" role="img" width="10" height="10"><title>{html.escape(title)}</title></svg>'
    w, left, bar, gap, top = 860, 330, 14, 4, 28
    vmax = max(max(i["value"], i.get("marker") or 0.0) for i in items) or 1.0
    scale = (w - left - 70) / vmax
    h = top + len(items) * (bar + gap) + 34
    out = [f'<svg class="figure" role="img" xmlns="http://www.w3.org/2000/svg" width="{w}" '
           f'height="{h}" viewBox="0 0 {w} {h}" font-size="11" font-family="sans-serif">',
           f"<title>{html.escape(title)}</title>",
           f'<text x="{left}" y="16" font-size="13" font-weight="bold">{html.escape(title)}</text>']
    for k, it in enumerate(items):
        y = top + k * (bar + gap)
        colour = KIND_COLOURS.get(it.get("kind", ""), "#555")
        bw = max(1.0, it["value"] * scale)
        out.append(f'<text x="{left - 6}" y="{y + bar - 3}" text-anchor="end">'
                   f'{html.escape(it["label"][:60])}</text>')
        out.append(f'<rect class="bar" x="{left}" y="{y}" width="{bw:.1f}" height="{bar}" '
                   f'fill="{colour}"><title>{html.escape(it["label"])}: '
                   f'{it["value"]:.{decimals}f}</title></rect>')
        out.append(f'<text x="{left + bw + 4:.1f}" y="{y + bar - 3}">'
                   f'{it["value"]:.{decimals}f}</text>')
        m = it.get("marker")
        if m is not None and math.isfinite(m):
            x = left + m * scale
            out.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{y - 1}" y2="{y + bar + 1}" '
                       f'stroke="black" stroke-width="2"/>')
    y = top + len(items) * (bar + gap) + 14
    out.append(f'<line x1="{left}" x2="{w - 70}" y1="{y - 10}" y2="{y - 10}" stroke="#999"/>')
    out.append(f'<text x="{left}" y="{y + 8}">{html.escape(axis)}</text>')
    out.append("</svg>")
    return "".join(out)


def predictor_figure(data: dict) -> str:
    rows = (data.get("predictor_board") or {}).get("summary") or []
    items = [{"label": _label(r), "value": r.get("f1"), "kind": r.get("kind"),
              "marker": r.get("oracle_f1_same_cells") if r.get("kind") != "oracle" else None}
             for r in rows if r.get("cells_scored")]
    return svg_bars("Mean NLOS F1 on unseen cells (tick: the oracle rule on the same cells)",
                    items, "NLOS F1 at the predictor's own threshold", 3)


def localizer_figure(data: dict) -> str:
    rows = (data.get("localizer_board") or {}).get("summary") or []
    items = [{"label": f"{r['variant']} ({r['datasets']})", "value": r.get("err2d_mean_m"),
              "kind": r.get("kind")} for r in rows]
    return svg_bars("Online mean 2-D error, mean over the datasets each row ran on (count)",
                    items, "metres (shorter is better)", 2)


def html_report(data: dict) -> str:
    """The board as one self-contained HTML page (no network)."""
    secs = report_sections(data)
    figures = {"predictor-summary": predictor_figure(data),
               "localizer-summary": localizer_figure(data)}
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             "<title>gnss-outliers leaderboard</title>",
             '<meta name="viewport" content="width=device-width, initial-scale=1">',
             f"<style>{CSS}</style></head><body>", "<h1>Leaderboard</h1>",
             *[f'<p class="meta">{html.escape(x)}</p>' for x in _meta_lines(data)],
             *[f'<p class="meta">{html.escape(x)}</p>' for x in EXPLAIN],
             "<p class=meta>Click a column header to sort its table.</p>"]
    for anchor, heading, df in secs:
        parts.append(f'<h2 id="h-{anchor}">{html.escape(heading)}</h2>')
        if anchor in figures:
            parts.append(f'<figure id="fig-{anchor}">{figures[anchor]}</figure>')
        parts.append(_html_table(anchor, df))
    bases = data.get("closed_loop_bases") or {}
    if bases:
        parts.append("<h2>Closed-loop bases</h2><ul>")
        parts += [f"<li><code>{html.escape(m)}</code>: <code>{html.escape(b['base'])}</code> — "
                  f"{html.escape(b['chosen'])}</li>" for m, b in bases.items()]
        parts.append("</ul>")
    if data.get("notes"):
        parts.append("<h2>Notes</h2><ul>")
        parts += [f"<li>{html.escape(n)}</li>" for n in data["notes"]]
        parts.append("</ul>")
    parts += [f"<script>{SCRIPT}</script>", "</body></html>"]
    return "\n".join(parts)
