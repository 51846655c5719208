"""The learner side computes what it computed before its redesign: logs, parameters (models, optimizers,
duals) and actions after a few synchronous updates (tests/golden.py, recorded on main of 2026-12-21), and
models saved then load and act as they did."""

import json

import numpy as np
import pytest
import torch as th
from golden import (
    COMMON,
    GOLDEN,
    RECORDED_ON,
    ROLLOUTS,
    RUNS,
    SAVED,
    SAVED_GOLDEN,
    fixed_stretch_actions,
    max_difference,
    recording_machine,
    run,
)

from sb3_ald import ALD, VMPO

# Bit for bit on the machine and torch that recorded them (golden.json). Elsewhere a CPU's kernels sum in
# another order, and Adam can turn a near-zero gradient's rounding into a step of either sign: up to 2 lr per
# update (running here with 2 torch threads instead of 1 moved a parameter by 2.3e-4). On another machine
# the check is that bound; re-record there (python tests/golden.py) before changing the learner side.
SAME_MACHINE = json.loads(RECORDED_ON.read_text()) == recording_machine()
TOLERANCE = 1e-5 if SAME_MACHINE else 2 * COMMON["learning_rate"] * ROLLOUTS * COMMON["n_epochs"]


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
def test_a_model_saved_before_loads_and_acts_as_it_did(name):
    saved = th.load(SAVED_GOLDEN, weights_only=False)[name]
    cls = ALD if name == "ald" else VMPO
    model = cls.load(SAVED[name], device="cpu")
    difference, where = max_difference(model.get_parameters(), saved["parameters"])
    assert difference == 0.0, f"{where} changed in loading"
    np.testing.assert_array_equal(fixed_stretch_actions(model), saved["actions"])
