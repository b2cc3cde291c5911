"""Figure conventions: one style per variant everywhere, distinct within a figure."""

from __future__ import annotations

from gnss_outliers.pipelines.plots import curves_png, variant_style


def test_a_variant_has_the_same_style_in_every_call_and_kernels_share_a_family_colour():
    assert variant_style("cauchy_95") == variant_style("cauchy_95")
    assert variant_style("xgboost:exclude/cauchy_95") == variant_style(
        "xgboost:exclude/cauchy_95")
    # lower efficiency: the same hue, lighter
    c95, c80 = variant_style("cauchy_95")["color"], variant_style("cauchy_80")["color"]
    assert c95 != c80 and int(c80[1:3], 16) >= int(c95[1:3], 16)
    # a strategy changes the dash pattern, a model the colour
    a, b = variant_style("lstm:exclude/lcauchy_50"), variant_style("lstm:inflate/lcauchy_50")
    assert a["color"] == b["color"] and a["linestyle"] != b["linestyle"]
    assert variant_style("xgboost:exclude/x")["color"] != a["color"]


def test_the_usual_closed_loop_rows_get_distinct_styles():
    rows = ["gaussian", "fair_95", "cauchy_90", "gm_90", "huber_95", "tukey_85", "lcauchy_50",
            "gmm", "mhgmm", "mhgmm_mpma", "xgboost:exclude/lcauchy_50",
            "lstm:inflate/lcauchy_50", "te_lstm:exclude/lcauchy_50",
            "cn0_threshold:exclude/lcauchy_50"]
    styles = {(variant_style(r)["color"], variant_style(r)["linestyle"]) for r in rows}
    assert len(styles) == len(rows)


def test_training_curves_render():
    png = curves_png({"train_loss": [0.7, 0.5, 0.4], "val_loss": [0.8, 0.6, 0.55]}, "t")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
