"""Real human demonstrations (iflow, MIT licence) as external cases."""
import pytest

from cpgjax import demonstration, fit, report
from cpgjax.errors import InputError
from tests.conftest import iflow_demo


@pytest.mark.slow
@pytest.mark.parametrize("name,index", [("IShape", 0), ("OShape", 0), ("RShape", 0), ("RShape", 1)])
def test_iflow_planar(name, index):
    res = fit.fit(iflow_demo(name, index), 100.0, name=name)
    rep = report.check(res.model, grid=32, n_recovery=100)
    assert rep["orbital_nrmse"] <= 0.005 and rep["hausdorff"] <= 0.02
    assert rep["period_error"] <= 0.01
    assert rep["recovery"]["recovered_fraction"] == 1.0 and rep["recovery"]["median"] <= 0.10
    assert rep["basin"]["converged_fraction_band"] >= 0.99


def test_iflow_too_short_is_a_clear_error():
    # SShape's first 100 samples hold 1.2 loops: below the 1.5 periods a cycle estimate needs.
    with pytest.raises(InputError, match="fewer than 1.5 periods recorded"):
        fit.fit(iflow_demo("SShape", 0)[:100], 100.0, name="SShape")


def test_a_long_lag_judged_over_a_few_starts_does_not_outvote_the_period():
    """SShape holds 2.4 loops of 83-84 samples. At twice the period only 12 of its 201 samples are left to judge
    the path's return, and their median (0.03, standardised) beat the period's over 105 starts (0.11): the
    period came out doubled and the recording was refused as 1.2 loops. A lag now counts only over as many
    starts as 1.5 periods leave at the period itself (0.35 of the lag)."""
    x = iflow_demo("SShape", 0)
    assert demonstration.estimate_period(x, "SShape") == pytest.approx(83.0, abs=2)
    cf = demonstration.extract_cycle(x, 100.0, "SShape")
    assert cf.cycle.period == pytest.approx(0.84, abs=0.02) and cf.loops >= 1
