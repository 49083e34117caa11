"""The scenario family's production scenarios build and run (one per configuration: see
test_sdf_models._runs), in a file of their own so that the test workers share the cost."""

import pytest
from test_sdf_models import _runs, run_short


@pytest.mark.parametrize(
    "file,name", [fn for fn in _runs() if fn[0].name == "scenario_family.yaml"], ids=lambda x: getattr(x, "stem", x)
)
def test_scenario_builds_and_runs_short(file, name):
    run_short(file, name)
