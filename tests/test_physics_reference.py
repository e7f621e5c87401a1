"""The exact chain solves the reference state of every ensemble draw, the hard one included.

Member 4 of the seed-0 ensemble (the draw ``bench accuracy --physics exact`` and ``bench
calibration`` lost) has a short pre-sliding length on cable 1 (0.0116 mm) and offsets that leave
the pretensioned cables a net moment: its reference state bends and axially compresses the tube
enough to slide cable 1's proximal edges by half a pre-sliding length.  Newton's linearised
friction states then miss the Dahl law by more than the shape's residual, and a line search on
``max|r|`` stalled at 5.8e-4.
"""

from __future__ import annotations

import numpy as np
import pytest

from bayes_proprio.physics import ExactChain
from bayes_proprio.physics.params import STANDARD_GRAVITY_MM_S2
from bayes_proprio.twin.ensemble import draw_members
from bayes_proprio.twin.exact import exact_params, simulate_exact
from bayes_proprio.twin.scenario import load_scenario

G = 9.80665e-3  # N per gram


@pytest.fixture(scope="module")
def member4():
    sc = load_scenario("free_bending")
    m = draw_members(sc, 5, 0)[4]  # drawn exactly as the ensemble draws it
    return sc, m


def test_member_4_is_the_draw_that_stalled(member4):
    _, m = member4
    np.testing.assert_allclose(m.draws["cable_modulus_rel"], [-0.2388, 0.2742], atol=1e-4)
    np.testing.assert_allclose(m.draws["cable_offset_mm"], [-0.0200, -0.0453], atol=1e-4)
    np.testing.assert_allclose(m.draws["presliding_mm"], [0.0302, 0.0116], atol=1e-4)


def test_its_reference_state_converges_and_the_whole_chain_balances(member4):
    sc, m = member4
    p = exact_params(sc, m.draws)
    ref = ExactChain(p).reference
    assert ref.converged and ref.residual <= 1e-9
    assert ref.equilibrium_error < 1e-9  # elastica base wrench against the free-body sum [N, N*mm]
    assert np.abs(ref.segment_balance).max() < 1e-9  # every channel balances
    # whole chain, independently of the solver: the base carries the robot's weight and the two
    # motor-side pulls at the pretension (the cable spans are internal to robot + cables)
    mass_g = p.channel_mass.sum() + p.flexure_mass.sum()
    f = mass_g * 1e-6 * p.gravity + p.pretension * p.exit_direction.sum(axis=0)
    np.testing.assert_allclose(ref.base_wrench[:3], f, atol=1e-12)
    assert f[0] == pytest.approx(-mass_g * G * np.linalg.norm(p.gravity) / STANDARD_GRAVITY_MM_S2, rel=1e-12)
    # the offsets' net moment bends it a little: a reference state near straight, not straight
    assert 0.0 < abs(ref.tip_position[0]) < 0.1


def test_the_rig_tares_there_and_its_first_second_solves(member4):
    sc, m = member4
    chain = ExactChain(exact_params(sc, m.draws))
    # the rig's reference step: cable 0 displacement-controlled at its zero, the antagonist at the
    # pretension, friction on: the same state as the chain's frictionless reference
    st = chain.reset().step([0.0, sc.exact.pretension_n])
    assert st.converged and st.residual <= 1e-9 and st.equilibrium_error < 1e-9
    np.testing.assert_allclose(st.base_wrench, chain.reference.base_wrench, atol=1e-9)
    np.testing.assert_allclose(st.motor_tension, sc.exact.pretension_n, atol=1e-9)
    res = simulate_exact(sc, duration_s=1.0, seed=m.noise_seed, draws=m.draws)
    assert res.n_failed == 0
    assert np.isfinite(res.physics_meta["reference_state"]["tare_wrench_sensor_frame"]).all()
