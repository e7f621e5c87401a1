"""Online self-calibration of the cable offsets from contact-free torque channels."""
from __future__ import annotations

import numpy as np
import pytest

from bayes_proprio.decoupling import cable_wrench, decouple
from bayes_proprio.errors import InputError, ShapeError
from bayes_proprio.filters.offsets import OffsetSelfCalibration
from bayes_proprio.measurement import NoiseModel


def _feed(cal, nominal, truth, tensions, rng, n_ft=4):
    nm = cal.noise
    for T in tensions:
        w = cable_wrench(truth, T) + rng.normal(0, nm.ft_std, 6) / np.sqrt(n_ft)
        T_meas = T + rng.normal(0, nm.tension_std, len(T))
        cal.add(decouple(nominal, w, T_meas)[3:], T_meas, n_ft)


def test_recovers_a_two_percent_offset_error_of_the_loaded_cable(ncr):
    truth = ncr.scaled(offset=0.98)
    rng = np.random.default_rng(0)
    cal = OffsetSelfCalibration(ncr, NoiseModel(), floor_rel=0.0)
    # cable 0 pulled from 0.3 to 1.5 N, its antagonist slack (load cell noise around zero)
    T = np.column_stack([np.linspace(0.3, 1.5, 2000), np.zeros(2000)])
    _feed(cal, ncr, truth, T, rng)
    d_nom = np.array([c.offset for c in ncr.cables])
    ratio = cal.offsets / d_nom
    assert ratio[0] == pytest.approx(0.98, abs=1e-3)
    assert abs(cal.delta[0] - (0.98 - 1) * d_nom[0]) < 3 * cal.std[0]
    # the slack cable taught nothing: prior mean and prior spread (the noise model's 1%)
    assert ratio[1] == 1.0
    assert cal.std[1] == pytest.approx(0.01 * abs(d_nom[1]))
    # and the calibrated design carries the estimate, nothing else changed
    des = cal.calibrated_design()
    assert [c.offset for c in des.cables] == pytest.approx(cal.offsets.tolist())
    assert des.material == ncr.material and des.n_joints == ncr.n_joints


def test_both_cables_loaded_are_calibrated_separately(ncr):
    truth = ncr.scaled(offset=1.02)
    rng = np.random.default_rng(1)
    cal = OffsetSelfCalibration(ncr, NoiseModel(), floor_rel=0.0)
    s = np.linspace(0, 1, 3000)
    T = np.column_stack([0.3 + 1.2 * s, 1.5 - 1.1 * s])  # an antagonistic pair with preload
    _feed(cal, ncr, truth, T, rng)
    d_nom = np.array([c.offset for c in ncr.cables])
    np.testing.assert_allclose(cal.offsets / d_nom, 1.02, atol=2e-3)


def test_floor_prior_and_bad_input(ncr):
    cal = OffsetSelfCalibration(ncr)
    d_nom = np.abs([c.offset for c in ncr.cables])
    np.testing.assert_allclose(cal.std, 0.01 * d_nom)  # the prior: NoiseModel.model_offset_rel
    assert cal.blocks == 0 and np.all(cal.delta == 0)
    rng = np.random.default_rng(2)
    _feed(cal, ncr, ncr, np.column_stack([np.linspace(0.3, 1.5, 3000), np.zeros(3000)]), rng)
    assert cal.std[0] == pytest.approx(0.005 * d_nom[0])  # the floor: the data say more than the model is worth
    n = cal.blocks
    cal.add(np.array([np.nan, 0.0, 0.0]), np.array([1.0, 0.0]), 4)  # a flagged block is ignored
    assert cal.blocks == n and np.all(np.isfinite(cal.delta))
    with pytest.raises(ShapeError, match="tensions"):
        cal.add(np.zeros(3), np.zeros(3), 4)
    with pytest.raises(InputError, match="floor_rel"):
        OffsetSelfCalibration(ncr, floor_rel=0.02)
    with pytest.raises(InputError, match="prior_rel"):
        OffsetSelfCalibration(ncr, prior_rel=-1.0)
    cal.reset()
    assert cal.blocks == 0
