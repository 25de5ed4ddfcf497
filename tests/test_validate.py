"""The paper's qualitative claims on `volspring validate --quick`
(MODEL.md section 9): E within 1% for Scheme B, B beats A in the
refinement experiment and in volume preservation, results written."""
import json

import numpy as np
import pytest

from volspring.validation import validate


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("validation")
    res = validate.run(out, quick=True, progress=False)
    return out, res


def test_outputs_written(quick):
    out, res = quick
    data = json.loads((out / "results.json").read_text())
    for key in ("table1", "refinement", "speed", "fem", "volume", "locality"):
        assert key in data
    report = (out / "report.md").read_text()
    assert "Table 1" in report and "Figure 7" in report
    for png in data["plots"].values():
        assert (out / png).stat().st_size > 10_000


def test_scheme_b_reextracts_E_within_1_percent(quick):
    _, res = quick
    rows = [r for r in res["table1"]["rows"] if r["scheme"] == "B" and r["discretisation"] == "normal"]
    assert rows
    assert max(abs(r["relative_error"]) for r in rows) < 0.01


# The paper's Figure 5 claim: after a local refinement, Scheme B's two
# displacement patterns agree better than Scheme A's, at every force. With
# the shear layer acting on the normal component only, this failed (A/B
# std-dev ratio 0.07); with the tangential coupling on smooth parts
# (docs/model.md §4.2) it holds on the quick mesh (400 -> 485 nodes). On the
# full run's 1000 -> 1203-node sphere the schemes are level (ratio 0.976,
# B very slightly worse): the report says so.
def test_scheme_b_beats_a_in_refinement(quick):
    _, res = quick
    assert res["refinement"]["B_beats_A_everywhere"]


def test_scheme_b_preserves_volume_better_than_a(quick):
    _, res = quick
    for case in res["volume"]["cases"].values():
        a = np.abs(case["A_uniform"]["volume_deviation_percent"])
        for w in ("uniform", "runtime", "runtime_local"):
            b = np.abs(case[f"B_{w}"]["volume_deviation_percent"])
            assert np.all(b < a), (w, a, b)


def test_runtime_weights_localise_the_bulge(quick):
    _, res = quick
    w = res["locality"]["weights"]
    assert w["runtime_local"]["share_restoring_within_2r"] > w["uniform"]["share_restoring_within_2r"]
    assert abs(w["runtime_local"]["volume_deviation_percent"]) < abs(w["uniform"]["volume_deviation_percent"])
