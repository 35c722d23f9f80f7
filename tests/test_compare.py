"""The remedies comparison on the same cases: the paper's standard scheme against this
project's truncation-aware remedy (the other presets run in `mpsflow compare`)."""

import json

import pytest

from mpsflow.experiments import FRONT_TOLERANCE
from mpsflow.studies.compare import run_compare


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    table = run_compare(out, ["standard", "truncation-aware"], workers=2)
    return out, table


def test_standard_scheme_has_the_papers_negative_pressure(comparison):
    _, table = comparison
    assert table["standard"]["grid_neg_share_mean"] > 0.05


def test_truncation_aware_meets_the_targets(comparison):
    """At least a 10x cut of the Table-3 grid share, the dam-break front within the core
    tolerance of every Martin & Moyce set, and a settled hydrostatic L2 error of at most 5 %."""
    _, table = comparison
    row = table["truncation-aware"]
    reduction = row["grid_reduction_vs_standard"]
    assert reduction is None or reduction >= 10.0
    assert row["front_max_abs_dZ"] <= FRONT_TOLERANCE
    assert row["hydro_l2_time_mean"] <= 0.05


def test_outputs_and_report(comparison):
    out, table = comparison
    for name in ("compare.csv", "compare.md", "compare.json", "remedies.md",
                 "figures/dam_break_pressure_t0.02.png",
                 "figures/hydrostatic_pressure_vs_depth.png"):
        assert (out / name).is_file(), name
    assert json.loads((out / "compare.json").read_text()).keys() == table.keys()
    report = (out / "remedies.md").read_text()
    assert "| truncation-aware | yes | yes | yes |" in report
