"""The learner side computes what it computed before its redesign: logs, parameters (models, optimizers,
duals) and actions after a few synchronous updates (tests/golden.py, recorded on main of 2026-12-21), and
models saved then load and act as they did."""

import numpy as np
import pytest
import torch as th
from golden import GOLDEN, RUNS, SAVED, fixed_stretch_actions, max_difference, run

from sb3_ald import ALD, VMPO

# Recorded and checked bit for bit on one machine; another CPU's kernels may round differently.
TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def golden() -> dict:
    return th.load(GOLDEN, weights_only=False)


@pytest.mark.parametrize("name", RUNS)
def test_a_few_synchronous_updates_compute_what_they_computed_before(name, golden):
    got = run(name)
    assert len(got["log"]) == len(golden[name]["log"]) > 1
    difference, where = max_difference(got, golden[name])
    assert difference <= TOLERANCE, f"{name}: {difference:.3g} at {where}"


@pytest.mark.parametrize("name", SAVED)
def test_a_model_saved_before_loads_and_acts_as_it_did(name, golden):
    cls = ALD if name == "ald" else VMPO
    model = cls.load(SAVED[name], device="cpu")
    difference, where = max_difference(model.get_parameters(), golden[name]["parameters"])
    assert difference == 0.0, f"{where} changed in loading"
    np.testing.assert_array_equal(fixed_stretch_actions(model), golden[name]["actions"])
