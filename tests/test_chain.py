"""Chain statics: oracle agreement, equilibrium, symmetry, friction, slack, round trip, status."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_proprio.design import load_preset
from bayes_proprio.errors import InputError, ShapeError
from bayes_proprio.mechanics.chain import ChainModel, Contact, SolveStatus
from bayes_proprio.mechanics.reference import ReferenceChain

RNG = np.random.default_rng(20261212)


@pytest.fixture(scope="module")
def ncr2():
    return load_preset("ncr_3p5mm").with_elements(2)


@pytest.fixture(scope="module")
def model2(ncr2):
    return ChainModel(ncr2)


@pytest.fixture(scope="module")
def tight2(ncr2):
    """Solved to 1e-12 for the comparison with the NumPy reference (the default is 1e-9)."""
    return ChainModel(ncr2, tol=1e-12)


# ---------------------------------------------------------------- oracle
@pytest.mark.parametrize("case", range(6))
def test_force_mode_matches_numpy_reference(ncr2, tight2, case):
    rng = np.random.default_rng(case)
    T = [rng.uniform(0.5, 7.0), rng.uniform(0.0, 1.0)]
    F = rng.normal(0.0, 0.15, 3)
    s_c = rng.uniform(0.5, tight2.length)
    eta = rng.uniform(-1, 1, 2)
    side = 1.0 if case % 2 else -1.0
    sol = tight2.solve_force(T, Contact(F, s_c, side), eta=eta)
    ref = ReferenceChain(ncr2).solve_force(T, F, s_c, eta, side)
    assert sol.converged and ref["success"]
    np.testing.assert_allclose(sol.q, ref["q"], atol=1e-9)
    np.testing.assert_allclose(sol.displacements, ref["displacements"], atol=1e-9)
    np.testing.assert_allclose(sol.wrench, ref["wrench"], atol=1e-9)
    np.testing.assert_allclose(sol.contact_point, ref["contact_point"], atol=1e-9)


@pytest.mark.parametrize("disp", [[1.0, -0.8], [2.0, -1.0], [2.5, -2.5], [-1.5, 1.5]])
def test_displacement_mode_matches_numpy_reference(ncr2, tight2, disp):
    sol = tight2.solve_displacement(disp, Contact([0.1, 0.0, -0.05], 14.0))
    ref = ReferenceChain(ncr2).solve_displacement(disp, [0.1, 0.0, -0.05], 14.0)
    assert sol.converged and ref["success"]
    np.testing.assert_allclose(sol.tensions, np.maximum(ref["tensions"], 0), atol=1e-7)
    np.testing.assert_allclose(sol.q, ref["q"], atol=1e-8)


# ---------------------------------------------------------------- global equilibrium
def _rot(phi, fr, fa):
    c, s = np.cos(phi), np.sin(phi)
    return c * fr + s * fa, -s * fr + c * fa


def _my(px, pz, fx, fz):
    return pz * fx - px * fz


TWO = [Contact([0.18, 0.07, -0.09], 10.4), Contact([-0.1, 0.0, 0.05], 10.9, -1.0)]


@pytest.mark.parametrize(
    "contacts",
    [
        [Contact([0.18, 0.07, -0.09], s, side)]
        for s, side in [(10.4, 1.0), (13.2, -1.0), (21.9, 1.0), (0.5, 1.0), (5.0, -1.0)]
    ]
    + [TWO],
    ids=["flexure", "flexure-push", "tip", "base", "channel", "two-contacts"],
)
@pytest.mark.slow
def test_every_rigid_body_is_in_equilibrium(ncr2, model2, contacts):
    """Forces and moments on every rigid body of the robot (channels, element nodes, the base with
    the sensor's reaction) sum to zero: beams' end loads, cable bend forces, contacts, sensor."""
    eta = np.array([0.6, -0.4])
    sol = model2.solve_force([5.0, 0.8], contacts, eta=eta)
    assert sol.converged
    d = model2.element_loads(sol)
    kin, eload, cl, span, tch, tsp, fidx = d["kin"], d["eload"], d["cl"], d["span"], d["tch"], d["tsp"], d["fidx"]
    n = len(cl)
    nb = n + 1
    Fb = np.zeros((nb, 2))
    Mb = np.zeros(nb)

    def add(body, px, pz, fx, fz):
        Fb[body] += (fx, fz)
        Mb[body] += _my(px, pz, fx, fz)

    for j in range(n):
        fx, fz = _rot(kin[j, 2], eload[j, 0], eload[j, 1])
        M = eload[j, 2]
        tx, tz, bx, bz = kin[j, 3], kin[j, 4], kin[j, 0], kin[j, 1]
        # beam j acts on its tip body (j + 1) with -F, -M (about its tip) ...
        add(j + 1, tx, tz, -fx, -fz)
        Mb[j + 1] -= M
        # ... and on its base body (j) with +F at the base, moment M + (tip - base) x F
        add(j, bx, bz, fx, fz)
        Mb[j] += M + _my(tx - bx, tz - bz, fx, fz)
    for a, cab in enumerate(ncr2.cables):
        dd = cab.offset
        for f in range(cab.end_joint):
            j0, j1 = fidx[f]
            ex, ez, Bx, Bz = span[a, f, 3:7]
            # A_f on the body before element j0: span towards B (-e), channel towards the proximal side
            c0, s0 = np.cos(kin[j0, 2]), np.sin(kin[j0, 2])
            Ax, Az = kin[j0, 0] + c0 * dd, kin[j0, 1] - s0 * dd
            tx_, tz_ = s0, c0  # channel axis (distal direction)
            add(j0, Ax, Az, -tsp[a, f] * ex - tch[a, f] * tx_, -tsp[a, f] * ez - tch[a, f] * tz_)
            # B_f on the body after element j1: span towards A (+e), channel towards distal
            c1, s1 = np.cos(kin[j1, 5]), np.sin(kin[j1, 5])
            add(j1 + 1, Bx, Bz, tsp[a, f] * ex + tch[a, f + 1] * s1, tsp[a, f] * ez + tch[a, f + 1] * c1)
        # the channel tension in the anchoring channel ends at the anchor, on the same line as B
        f = cab.end_joint - 1
        j1 = fidx[f, 1]
        c1, s1 = np.cos(kin[j1, 5]), np.sin(kin[j1, 5])
        Bx, Bz = span[a, f, 5:7]
        add(j1 + 1, Bx + 0.3 * s1, Bz + 0.3 * c1, -tch[a, f + 1] * s1, -tch[a, f + 1] * c1)
        # base exit: towards the motor and along channel 1 (distal)
        T0 = sol.tensions[a]
        e = cab.exit_direction
        add(0, dd, 0.0, T0 * e[0] + tch[a, 0] * 0.0, T0 * e[2] + tch[a, 0] * 1.0)
    # contacts
    for k, c in enumerate(contacts):
        add(d["body"][k], sol.contact_points[k, 0], sol.contact_points[k, 2], c.force[0], c.force[2])
    # sensor reaction on the base: -(wrench), moved from the sensor origin to the base origin
    W = sol.wrench
    p = ncr2.ft_sensor.offset
    Mbase = W[3:] - np.cross(p, W[:3])
    Fb[0] -= (W[0], W[2])
    Mb[0] -= Mbase[1]
    np.testing.assert_allclose(Fb, 0.0, atol=1e-9)
    np.testing.assert_allclose(Mb, 0.0, atol=1e-8)
    # and the whole robot: the out-of-plane components close too
    Fw = sum(c.force for c in contacts) + sum(sol.tensions[a] * c.exit_direction for a, c in enumerate(ncr2.cables))
    np.testing.assert_allclose(W[:3], Fw, atol=1e-12)


def test_two_contacts_at_one_point_act_as_their_sum(model2):
    F = np.array([0.08, 0.0, -0.03])
    one = model2.solve_force([4.0, 0.5], Contact(2.5 * F, 12.3))
    two = model2.solve_force([4.0, 0.5], [Contact(F, 12.3), Contact(1.5 * F, 12.3)])
    np.testing.assert_allclose(two.q, one.q, atol=1e-11)
    np.testing.assert_allclose(two.wrench, one.wrench, atol=1e-11)


def test_two_contacts_differ_from_their_resultant_at_one_point(model2):
    """The paper's multi-contact experiment: a single-contact model cannot reproduce two contacts."""
    a, b = Contact([-0.1, 0, 0], 8.0), Contact([-0.2, 0, 0], 18.0)
    two = model2.solve_force([4.0, 0.5], [a, b])
    assert two.converged
    # the single contact with the same force and the same base moment sits between them
    resultant = a.force + b.force
    s_eq = (8.0 * 0.1 + 18.0 * 0.2) / 0.3
    one = model2.solve_force([4.0, 0.5], Contact(resultant, s_eq))
    assert np.abs(one.tip_position() - two.tip_position()).max() > 1e-3


# ---------------------------------------------------------------- symmetry and limits
def test_zero_input_gives_a_straight_robot(model2):
    sol = model2.solve_force([0.0, 0.0])
    assert sol.converged
    np.testing.assert_allclose(sol.q, 0.0, atol=1e-14)
    np.testing.assert_allclose(sol.tip_position(), [0.0, 0.0, model2.length], atol=1e-12)
    np.testing.assert_allclose(sol.displacements, 0.0, atol=1e-14)
    np.testing.assert_allclose(sol.wrench, 0.0, atol=1e-14)


def test_mirrored_inputs_give_mirrored_shapes(model2):
    F = np.array([0.12, 0.03, -0.05])
    a = model2.solve_force([4.0, 0.7], Contact(F, 12.0, -1.0), eta=[0.5, -0.2])
    b = model2.solve_force([0.7, 4.0], Contact(F * [-1, 1, 1], 12.0, -1.0), eta=[-0.2, 0.5])
    # both solved to the default tolerance (1e-9 in the BCM residual): agreement to ~1e-8
    np.testing.assert_allclose(b.q[:, 0], -a.q[:, 0], atol=1e-8)
    np.testing.assert_allclose(b.q[:, 1], -a.q[:, 1], atol=1e-8)
    np.testing.assert_allclose(b.q[:, 2], a.q[:, 2], atol=1e-8)
    np.testing.assert_allclose(b.displacements, a.displacements[::-1], atol=1e-8)
    np.testing.assert_allclose(b.wrench * [-1, 1, 1, 1, -1, -1], a.wrench, atol=1e-8)


def test_without_friction_tension_is_uniform_along_the_cable(ncr2):
    m = ChainModel(ncr2.scaled(friction=0.0))
    sol = m.solve_force([6.0, 1.5], Contact([0.1, 0.0, 0.0], 11.0))
    np.testing.assert_allclose(sol.span_tensions, [[6.0] * 7, [1.5] * 7], rtol=1e-14)


def test_friction_attenuates_tension_towards_the_tip_when_pulled_in(model2):
    pulled = model2.solve_force([6.0, 0.0], eta=[1.0, 0.0]).span_tensions[0]
    paid = model2.solve_force([6.0, 0.0], eta=[-1.0, 0.0]).span_tensions[0]
    assert np.all(np.diff(pulled) < 0) and np.all(np.diff(paid) > 0)
    # capstan over the total wrap: the last span is T exp(-mu * wrap) with wrap ~ bend angle
    assert pulled[-1] < 6.0 and paid[-1] > 6.0


def test_more_tension_bends_monotonically_further(model2):
    T = np.linspace(0.0, 9.0, 31)
    batch = model2.solve_force_batch(np.column_stack([T, np.zeros_like(T)]))
    assert batch.converged.all()
    bend = batch.q[:, :, 1].sum(axis=1)
    disp = batch.displacements[:, 0]
    assert np.all(np.diff(bend) > 0) and np.all(np.diff(disp) > 0)


def test_out_of_plane_force_enters_the_wrench_but_not_the_shape(ncr2):
    """F_y does not bend the planar model; it only moves the contact point around the surface
    (theta_c).  With a vanishing surface radius the shape is independent of F_y, and the wrench
    gains exactly F_y and its moment about the sensor."""
    import dataclasses

    m = ChainModel(dataclasses.replace(ncr2, outer_diameter=1e-9))
    base = m.solve_force([3.0, 0.2], Contact([0.1, 0.0, -0.05], 15.0))
    oop = m.solve_force([3.0, 0.2], Contact([0.1, 0.25, -0.05], 15.0))
    np.testing.assert_allclose(oop.q, base.q, atol=1e-12)
    dW = oop.wrench - base.wrench
    r = oop.contact_point + ncr2.ft_sensor.offset  # contact point in the sensor frame
    np.testing.assert_allclose(dW, [0.0, 0.25, 0.0, -r[2] * 0.25, 0.0, r[0] * 0.25], atol=1e-9)
    # with the real radius, theta_c points the surface offset along the transverse force
    sol = ChainModel(ncr2).solve_force([3.0, 0.2], Contact([0.0, 0.25, 0.0], 15.0))
    assert sol.theta_c == pytest.approx(np.pi / 2)
    assert sol.contact_point[1] == pytest.approx(ncr2.outer_diameter / 2, rel=1e-6)


def test_contact_on_the_base_channel_does_not_bend(model2):
    sol = model2.solve_force([0.0, 0.0], Contact([0.3, 0.0, 0.0], 0.4))
    np.testing.assert_allclose(sol.q, 0.0, atol=1e-14)
    assert sol.wrench[0] == pytest.approx(0.3)


@pytest.mark.slow
def test_contact_inside_a_flexure_is_continuous_in_s_c(model2):
    s0, s1 = model2.design.flexure_spans()[3]
    s = np.linspace(s0 - 0.3, s1 + 0.3, 41)
    batch = model2.solve_force_batch([3.0, 0.2], np.tile([0.15, 0.0, 0.0], (41, 1)), s)
    assert batch.converged.all()
    tip = np.array([batch[i].tip_position() for i in range(41)])
    step = np.abs(np.diff(tip[:, 0]))
    # a jump where the contact enters or leaves the flexure would stand out of the smooth steps
    # (the slope changes there: a rigid channel against a bending beam, but the tip is continuous)
    assert np.abs(np.diff(step)).max() < 0.1 * step.max()


# ---------------------------------------------------------------- round trip and slack
@pytest.mark.parametrize("disp", [[1.2, -1.0], [2.4, -1.2], [0.8, 0.3]])
def test_displacement_then_force_mode_round_trip(tight2, disp):
    # solved to 1e-12: two solves of the default 1e-9 agree only to about 1e-9 times the
    # conditioning, which depends on the Jacobian each reuses (what the model solved before)
    c = Contact([0.08, 0.0, -0.04], 16.5)
    d = tight2.solve_displacement(disp, c, eta=[0.7, -0.7])
    f = tight2.solve_force(d.tensions, c, eta=[0.7, -0.7])
    assert d.converged and f.converged
    np.testing.assert_allclose(f.q, d.q, atol=1e-9)
    np.testing.assert_allclose(f.cable_lengths, d.cable_lengths, atol=1e-9)
    np.testing.assert_allclose(f.displacements[~d.slack], np.asarray(disp)[~d.slack], atol=1e-9)


def test_a_cable_that_would_push_goes_slack(model2):
    sol = model2.solve_displacement([2.0, -2.5])
    assert sol.converged
    assert sol.slack.tolist() == [False, True]
    assert sol.tensions[1] == 0.0
    # the slack cable's path is shorter than what it was paid out: a real gap
    assert sol.displacements[1] > -2.5


def test_negative_measured_tension_is_treated_as_slack(model2):
    sol = model2.solve_force([3.0, -0.02])
    assert sol.converged and sol.slack.tolist() == [False, True]
    assert sol.tensions[1] == 0.0


# ---------------------------------------------------------------- status honesty
def test_non_convergence_is_reported(ncr2):
    m = ChainModel(ncr2, max_iterations=1)
    sol = m.solve_force([7.0, 0.0], Contact([0.3, 0.0, 0.2], 12.0))
    assert not sol.converged
    assert sol.status == SolveStatus.MAX_ITER
    assert sol.residual > m.tol


def test_a_nan_in_the_cable_data_is_not_reported_as_converged(ncr2):
    """A NaN that gets into the compiled tables (the loaders refuse one; this bypasses them) must
    not come back as a converged solution with NaN outputs."""
    m = ChainModel(ncr2)
    good = m.solve_force([4.0, 0.0])
    assert good.converged and np.isfinite(good.displacements).all()
    m._cab[:, 1] = np.nan  # every cable's axial stiffness
    sol = m.solve_force([4.0, 0.0])
    assert not np.isfinite(sol.displacements).all()
    assert not sol.converged
    assert sol.status == SolveStatus.NOT_FINITE


def test_bcm_range_flag(model2):
    m1 = ChainModel(model2.design.with_elements(1))
    assert not m1.solve_force([9.0, 0.0]).bcm_in_range
    assert model2.solve_force([3.0, 0.0]).bcm_in_range


# ---------------------------------------------------------------- bad loads
@pytest.mark.parametrize(
    "kwargs,error,match",
    [
        (dict(tensions=[np.nan, 0.0]), InputError, r"tensions\[0\] = nan"),
        (dict(tensions=[1.0, 2.0, 3.0]), ShapeError, r"tensions must have shape"),
        (dict(tensions=[1.0, 0.0], force=[np.inf, 0, 0], s_c=3.0), InputError, r"contact 0 force\[0\] = inf"),
        (dict(tensions=[1.0, 0.0], force=[150.0, 0, 0], s_c=3.0), InputError, "units"),
        (dict(tensions=[1.0, 0.0], force=[0.1, 0, 0], s_c=-1.0), InputError, "s_c = -1.0"),
        (dict(tensions=[1.0, 0.0], force=[0.1, 0, 0], s_c=99.0), InputError, "outside the backbone"),
        (dict(tensions=[1.0, 0.0], eta=[1.5, 0.0]), InputError, r"eta\[0\] = 1.5"),
        (dict(tensions=[1.0, 0.0], force=[0.1, 0, 0], s_c=3.0, side=0.5), InputError, "side"),
        (dict(tensions=[1.0, 0.0], warm=np.zeros((3, 3))), ShapeError, "warm start"),
        (dict(tensions=[1.0, 0.0], force=np.zeros((1, 5, 3)), s_c=3.0), ShapeError, "max_contacts"),
    ],
)
def test_out_of_range_loads_get_their_own_error(model2, kwargs, error, match):
    with pytest.raises(error, match=match):
        model2.solve_force_batch(**kwargs)


def test_displacement_in_wrong_units_is_refused(model2):
    with pytest.raises(InputError, match="units"):
        model2.solve_displacement([25.0, 0.0])


def test_compiled_kernel_takes_the_containers_fields_in_their_order():
    """solve_batch splats its containers into the compiled kernel: a field out of order would
    hand the kernel another array of the same shape class without an error."""
    import inspect

    from bayes_proprio.mechanics import _kernel
    from bayes_proprio.mechanics._batch_arrays import (
        BatchLoads,
        BatchOutputs,
        JacobianCache,
        SolveSettings,
        WarmStarts,
    )
    from bayes_proprio.mechanics._design_arrays import DesignArrays

    # the kernel's names for the fields it renames
    kernel_name = {
        "DesignArrays": {"mu": "c_mu", "comp": "c_comp", "xi": "xi_table"},
        "BatchLoads": {"tensions": "T_meas", "force": "Fc", "in_contact": "contact_on", "displacements": "disp_set"},
        "WarmStarts": {"q": "q_warm", "x": "x_warm", "signature": "sig_warm"},
        "JacobianCache": {"jacobian": "Jf", "lu": "LU", "pivots": "piv", "valid": "jmeta"},
        "BatchOutputs": {
            "q": "out_q",
            "cables": "out_cab",
            "span_tensions": "out_tsp",
            "contact_points": "out_pc",
            "status": "out_status",
            "unknowns": "out_x",
            "n_call": "out_ncall",
            "contact_body": "out_body",
            "contact_zl": "out_zl",
            "wrench": "out_w",
            "signature": "out_sig",
            "tip": "out_tip",
        },
        "SolveSettings": {"max_iterations": "maxit"},
    }
    expected = []
    for c in (DesignArrays, BatchLoads, WarmStarts, JacobianCache, BatchOutputs, None, SolveSettings):
        if c is None:
            expected.append("xl")
            continue
        expected += [kernel_name[c.__name__].get(f, f) for f in c._fields]
    params = list(inspect.signature(_kernel._solve_batch_fields.py_func).parameters)
    assert params == expected
