"""The registry names every noise variant and online solver once; the factories agree."""

from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest

from gnss_outliers.estimation import registry
from gnss_outliers.estimation.localizer import online_solver
from gnss_outliers.estimation.strategies import StrategySettings, apply_strategy
from gnss_outliers.estimation.variants import make_noise


def test_every_registered_variant_is_built_by_make_noise_under_its_name():
    for name, spec in registry.NOISE_VARIANTS.items():
        assert spec.name == name and spec.text and "\n" not in spec.text, name
        assert make_noise(name).name == name


def test_make_noise_refuses_a_name_the_registry_lacks():
    with pytest.raises(ValueError, match="unknown noise model 'msm_em'"):
        make_noise("msm_em")
    with pytest.raises(TypeError, match="unknown parameter"):
        make_noise("msm_vbi", window=30)


def test_online_solvers_and_runners_agree():
    for name, spec in registry.ONLINE_SOLVERS.items():
        assert spec.name == name and spec.text and callable(online_solver(name))


def test_every_registered_strategy_is_applied_and_another_is_refused():
    obs = pd.DataFrame({"time_gps_s": [0.0, 0.0, 0.0, 0.0, 0.0], "sv_id": list("ABCDE"),
                        "gnss": ["G"] * 5, "pseudorange_m": [2.0e7] * 5,
                        "cn0_dbhz": [40.0] * 5, "el_deg": [45.0] * 5})
    pred = pd.DataFrame({"time_gps_s": [0.0] * 5, "sv_id": list("ABCDE"),
                         "p_nlos": [0.9, 0.1, 0.1, 0.1, 0.1],
                         "pr_error_pred_m": [30.0, 0.0, 0.0, 0.0, 0.0]})
    changed = {}
    for name in registry.STRATEGY_NAMES:
        assert registry.STRATEGIES[name].text and "\n" not in registry.STRATEGIES[name].text
        out = apply_strategy(name, obs, pred, StrategySettings(min_sats=4))
        changed[name] = [c for c in out.columns if c not in obs.columns]
    assert all(changed.values()), changed
    with pytest.raises(ValueError, match="unknown strategy 'drop'"):
        apply_strategy("drop", obs, pred)


def test_registry_groups_partition_the_variants():
    groups = (("gaussian",), registry.MESTIMATOR_VARIANTS, registry.ONE_SIDED_VARIANTS,
              registry.MIXTURE_VARIANTS)
    assert sum(groups, ()) == registry.VARIANT_NAMES


def test_importing_the_registry_is_cheap():
    code = ("import sys; import gnss_outliers.estimation.registry; "
            "print([m for m in ('gtsam', 'numpy', 'scipy', 'pandas') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_the_cli_variant_choices_are_the_registry_names(capsys):
    """``localize --variant`` accepts exactly the registered names; another is refused with
    one usage line and exit code 2 before anything runs."""
    from gnss_outliers.pipelines.cli import build_parser

    parser = build_parser()
    for name in registry.VARIANT_NAMES:
        args = parser.parse_args(["localize", "--dataset", "smartloc_berlin", "--variant", name])
        assert args.variant == name
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["localize", "--dataset", "smartloc_berlin", "--variant", "msm_em"])
    assert exc.value.code == 2
    assert "invalid choice: 'msm_em'" in capsys.readouterr().err
