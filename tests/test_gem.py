"""GEM cell solver: closed-form lattice moduli, finite-difference tangents, contact limits,
equilibrium checked independently, mixed control, restart and errors."""
import dataclasses
import math
import os
import pickle

import numpy as np
import pytest

from yade_fe2 import ConvergenceError, InputError, Material, _core
from yade_fe2.cell import Cell
from yade_fe2.gem import GemCell, SolverOptions, equilibrium_residual, unloaded_overlaps
from yade_fe2.gem_law import GemLaw


def hex_moduli(kn, kt, thickness):
    """Plane moduli of a hexagonal lattice of touching equal disks (affine, no prestress):
    λ = √3 (kn - kt) / (4t), μ = √3 (kn + kt) / (4t), independent of the disk size."""
    lam = math.sqrt(3) * (kn - kt) / (4 * thickness)
    mu = math.sqrt(3) * (kn + kt) / (4 * thickness)
    return np.array([[lam + 2 * mu, lam, 0], [lam, lam + 2 * mu, 0], [0, 0, mu]])


def bonded_hex(lattice, kn=5e4, kt=3.5e4, cohesion=1.0):
    cell = lattice("hex", 4, 4, 0.2e-3, fn=0.0, material=Material(kn=kn, kt=kt, cohesion=cohesion))
    cell.contacts.bonded[:] = True
    return cell


def fd_tangent(gem, de, h, mask=(False, False, False), target=None):
    """Central finite differences of the solver's own stress, each a fresh solve."""
    C = np.zeros((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        C[:, k] = (gem.copy().trial(de + e, mask, target).stress
                   - gem.copy().trial(de - e, mask, target).stress) / (2 * h)
    return C


@pytest.fixture(scope="module")
def packed60():
    from yade_fe2.packing import pack_cell

    return pack_cell(60, seed=3)


@pytest.fixture(scope="module")
def sheared(packed60):
    """The 60-grain cell equilibrated at 0.2 MPa, then 1.5 % drained biaxial compression."""
    gem = GemLaw.consolidated(packed60, 2e5).gem
    for _ in range(6):
        gem.step([0, -2.5e-3, 0], (True, False, True), [-2e5, 0, 0])
    return gem


@pytest.mark.parametrize("kn,kt", [(5e4, 3.5e4), (5e4, 5e4), (1e5, 1e4)])
def test_hex_lattice_tangent_equals_closed_form(lattice, kn, kt):
    gem = GemCell(bonded_hex(lattice, kn, kt))
    result = gem.trial(np.zeros(3))
    C = hex_moduli(kn, kt, 1e-3)
    assert np.abs(result.tangent - C).max() < 1e-9 * C.max()
    assert result.iterations == 0


def test_hex_lattice_affine_response_is_exact(lattice):
    """Uniform strain of a Bravais lattice stays affine: stress = C ε to first order."""
    gem = GemCell(bonded_hex(lattice))
    de = np.array([2e-7, -1e-7, 3e-7])
    result = gem.trial(de)
    C = hex_moduli(5e4, 3.5e4, 1e-3)
    assert np.allclose(result.stress, C @ de, rtol=2e-6, atol=1e-9 * C.max() * 3e-7)
    assert np.abs(result.strain_increment - de).max() == 0


def test_tangent_matches_finite_differences_in_stick(packed60):
    gem = GemLaw.consolidated(packed60, 2e5).gem
    de = np.array([0.0, -2e-6, 0.0])
    result = gem.copy().trial(de)
    assert result.n_sliding == 0
    C_fd = fd_tangent(gem, de, 1e-9)
    assert np.abs(result.tangent - C_fd).max() < 1e-5 * np.abs(C_fd).max()


def test_tangent_matches_finite_differences_with_sliding(sheared):
    de = np.array([0.0, -1e-4, 0.0])
    result = sheared.copy().trial(de)
    assert result.n_sliding > 0
    C_fd = fd_tangent(sheared, de, 1e-9)
    assert np.abs(result.tangent - C_fd).max() < 1e-4 * np.abs(C_fd).max()
    # The peer's affine estimate (1/V) Σ (kn nl⊗nl + kt tl⊗tl) is far off: non-affine
    # relaxation and sliding matter.
    cell = sheared.cell()
    l = cell.branch_vectors()
    n = l / np.linalg.norm(l, axis=1)[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    voigt = lambda a, b: np.column_stack([a[:, 0] * b[:, 0], a[:, 1] * b[:, 1], 0.5 * (a[:, 0] * b[:, 1] + a[:, 1] * b[:, 0])])
    m = cell.material
    C_affine = (m.kn * voigt(n, l).T @ voigt(n, l) + m.kt * voigt(t, l).T @ voigt(t, l)) / cell.volume
    assert abs(C_affine[1, 1] - C_fd[1, 1]) > 0.3 * abs(C_fd[1, 1])


def test_drained_biaxial_holds_lateral_stress_and_contact_limits(sheared):
    stress = sheared.stress
    assert abs(stress[0] + 2e5) < 1e-7 * 2e5
    assert abs(stress[2]) < 1e-7 * 2e5
    assert stress[1] < -2.5e5  # the axial stress rose above the confining stress
    cell = sheared.cell()
    c = cell.contacts
    assert np.all(c.fn < 0)
    assert np.all(np.abs(c.ft) <= cell.material.tan_phi * np.abs(c.fn) * (1 + 1e-12))
    assert np.any(np.abs(c.ft) >= cell.material.tan_phi * np.abs(c.fn) * (1 - 1e-12))
    assert equilibrium_residual(cell) < 1e-7


def test_stress_is_the_love_weber_average_and_symmetric(sheared):
    """Σ = (1/V) Σ f ⊗ l; its skew part is what moment balance of every grain leaves of it,
    -(1/V) Σ δ ft with δ the overlaps (branch length = r_i + r_j - δ): O(δ/d), tiny."""
    cell = sheared.cell()
    l = cell.branch_vectors()
    d = np.linalg.norm(l, axis=1)
    n = l / d[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    c = cell.contacts
    f = c.fn[:, None] * n + c.ft[:, None] * t
    sigma = np.einsum("ci,cj->ij", f, l) / cell.volume
    overlap = cell.radii[c.i] + cell.radii[c.j] - d
    skew = sigma[1, 0] - sigma[0, 1]
    assert abs(skew - (-np.sum(overlap * c.ft) / cell.volume)) < 1e-9 * abs(sigma).max()
    assert abs(skew) < 1e-3 * abs(sigma).max()
    symmetric = [sigma[0, 0], sigma[1, 1], 0.5 * (sigma[0, 1] + sigma[1, 0])]
    assert np.allclose(symmetric, sheared.stress, rtol=1e-10, atol=1e-6)


def test_pickled_cell_continues_bit_for_bit(sheared):
    a = sheared.copy()
    b = pickle.loads(pickle.dumps(sheared))
    # The motion since the candidates were made is part of the state: without it the resumed
    # cell's closing bound would restart at zero and miss the contacts its margin no longer covers.
    assert np.abs(sheared._core.motion_fluctuation).max() > 0
    assert np.array_equal(a._core.motion_fluctuation, b._core.motion_fluctuation)
    assert np.array_equal(a._core.motion_gradient, b._core.motion_gradient)
    for _ in range(8):
        ra = a.step([0, -2.5e-3, 0], (True, False, True), [-2e5, 0, 0])
        rb = b.step([0, -2.5e-3, 0], (True, False, True), [-2e5, 0, 0])
        assert np.array_equal(ra.stress, rb.stress)
        assert np.array_equal(ra.tangent, rb.tangent)
        assert a._core.closing_bound == b._core.closing_bound
        assert ra.refreshes == rb.refreshes
    assert a.refreshes == b.refreshes > sheared.refreshes
    assert np.array_equal(a.cell().centres, b.cell().centres)


def test_a_kept_trial_is_restored_and_committed_exactly(sheared):
    """GemLaw.keep / restore (the FE² solver's way back to its best iterate): the kept trial,
    restored after other trials and committed, goes on exactly as the trial committed at once;
    a law holding a kept trial still pickles (without it)."""
    de = np.array([2e-4, -5e-4, 0.0])
    ref = GemLaw(sheared.copy())
    s_ref, c_ref = ref.trial(de)
    ref.commit()
    law = GemLaw(sheared.copy())
    law.trial(de)
    law.keep()
    law.trial(1.3 * de)
    law.trial(1.1 * de)  # a repeated trial: starts from the one before
    assert pickle.loads(pickle.dumps(law))._kept is None
    law.restore()
    assert np.array_equal(law.last.stress, s_ref) and np.array_equal(law.last.tangent, c_ref)
    law.commit()
    assert np.array_equal(law.stress, s_ref)
    with pytest.raises(RuntimeError, match="keep"):
        law.restore()
    for _ in range(3):
        a, b = ref.trial(de), law.trial(de)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        ref.commit()
        law.commit()
    assert np.array_equal(ref.cell.centres, law.cell.centres)


def test_state_without_motion_gets_fresh_candidates(sheared):
    state = sheared.__getstate__()
    del state["motion"]
    old = GemCell.__new__(GemCell)
    old.__setstate__(state)
    assert old.refreshes == sheared.refreshes + 1
    assert not np.abs(old._core.motion_fluctuation).any()
    old.step([0, -1e-3, 0], (True, False, True), [-2e5, 0, 0])
    assert equilibrium_residual(old.cell()) < 1e-7


def test_unloaded_overlaps_finds_a_contact_the_solver_did_not_see(sheared):
    cell = sheared.cell()
    assert len(unloaded_overlaps(cell)[0]) == 0
    c = cell.contacts
    k = int(np.argmin(c.fn))  # the most compressed contact, dropped from the file
    keep = np.arange(len(c.fn)) != k
    cell.contacts = type(c)(c.i[keep], c.j[keep], c.shift[keep], c.fn[keep], c.ft[keep], c.bonded[keep])
    i, j, s = unloaded_overlaps(cell)
    assert len(i) == 1 and {int(i[0]), int(j[0])} == {int(c.i[k]), int(c.j[k])}


STALE_STEPS = 90  # the candidates are made again after steps 58 and 84


def test_no_state_is_accepted_beyond_the_largest_margin(sheared):
    """With max_margin = margin no refresh may widen the candidates. Where the motion of earlier
    steps since the candidates were made takes the grains to the margin, the candidates are made
    again at the committed state and the step goes on (the old rule failed there); where one step
    alone moves grains beyond it, the step fails instead of returning a state whose contacts were
    not all checked. Every state accepted has all its contacts among the candidates."""
    gem = sheared.copy()
    gem.options = dataclasses.replace(gem.options, max_margin=gem.options.margin, max_cuts=2)
    refreshes = gem.refreshes
    for _ in range(STALE_STEPS):
        gem.step([0, -2e-4, 0], (True, False, True), [-2e5, 0, 0])
        assert gem._core.closing_bound <= gem._core.margin
        assert len(unloaded_overlaps(gem.cell())[0]) == 0
    assert gem.refreshes >= refreshes + 2
    gem.options = dataclasses.replace(gem.options, margin=0.01, max_margin=0.01)
    with pytest.raises(ConvergenceError, match="beyond the largest candidate margin"):
        gem.step([0, -1e-3, 0], (True, False, True), [-2e5, 0, 0])


def test_capped_newton_steps_reach_the_same_equilibrium(sheared):
    """No Newton step moves a grain further than newton_max_move mean radii (a grain held by
    next to nothing would otherwise be thrown arbitrarily far); where the cap stops Newton, the
    continuation takes the cell to the same equilibrium."""
    opts = sheared.options.core()
    de, mask, target = np.array([0, -1e-3, 0]), [True, False, True], np.array([-2e5, 0, 0])
    free = sheared._core.copy()
    assert free.solve(de, mask, target, opts).damped_iterations == 0
    opts.newton_max_move = 1e-9
    capped = sheared._core.copy()
    rep = capped.solve(de, mask, target, opts)
    assert rep.converged and rep.damped_iterations > 0
    assert np.abs(np.array(capped.stress) - free.stress).max() < 1e-7 * np.abs(free.stress).max()


def test_trial_restarts_from_committed_state(sheared):
    gem = sheared.copy()
    first = gem.trial([0, -5e-4, 0]).stress
    gem.trial([0, 5e-4, 0])
    again = gem.trial([0, -5e-4, 0]).stress
    assert np.array_equal(first, again)
    assert np.array_equal(gem.stress, sheared.stress)


def test_consolidation_reaches_pressure(packed60):
    law = GemLaw.consolidated(packed60, 4e5)
    assert np.allclose(law.stress, [-4e5, -4e5, 0], rtol=0, atol=4e5 * 1e-8)
    fields = law.fields()
    assert 0.1 < fields["void_ratio"] < 0.3 and fields["coordination"] > 3


def test_cohesive_bonds_hold_in_tension_then_break_for_good(lattice):
    kn, r = 5e4, 0.2e-3
    c = 0.05  # N
    gem = GemCell(bonded_hex(lattice, cohesion=c))
    # stretching by eps opens the horizontal contacts by 2r*eps: tension kn*2r*eps
    eps_hold = 0.5 * c / (kn * 2 * r)
    held = gem.copy().trial([eps_hold, 0, 0])
    assert held.stress[0] > 0 and held.n_contacts == len(gem.cell().contacts)
    gem.step([4 * c / (kn * 2 * r), 0, 0])
    assert not gem.cell().contacts.bonded.any() if len(gem.cell().contacts) else True
    back = gem.step([-4 * c / (kn * 2 * r), 0, 0])
    assert back.stress[0] <= 1e-6  # no tension is carried once the bonds are broken


def test_bad_options_and_inputs_are_refused(lattice):
    with pytest.raises(InputError, match="tolerance"):
        SolverOptions(tol=0)
    with pytest.raises(InputError, match="margin"):
        SolverOptions(margin=-1)
    gem = GemCell(bonded_hex(lattice))
    with pytest.raises(InputError, match="finite"):
        gem.trial([np.nan, 0, 0])
    with pytest.raises(InputError, match="sigma3"):
        GemLaw.consolidated(bonded_hex(lattice), -1.0)


def test_an_absurd_strain_increment_is_refused_at_once_with_the_state(packed60):
    """A strain-driven increment beyond ``max_increment`` (a diverging FE² iterate asked cells
    for 2-11) is refused before any solve, with the committed state; stress-driven components
    are only a guess and do not count; the limit is a setting."""
    import time

    gem = GemCell(packed60)
    t = time.perf_counter()
    with pytest.raises(ConvergenceError, match="max_increment") as info:
        gem.trial([0.0, -0.6, 0.0])
    assert time.perf_counter() - t < 0.5 and info.value.state.n_grains == 60
    assert np.array_equal(info.value.state.centres, packed60.centres)
    with pytest.raises(ConvergenceError, match="max_increment"):
        GemCell(packed60, SolverOptions(max_increment=1e-3)).trial([0.0, -2e-3, 0.0])
    r = gem.trial([0.9, -1e-4, 0.0], (True, False, True), [-2e5, 0, 0])  # 0.9: a guess of a held component
    assert r.residual <= gem.options.tol
    with pytest.raises(InputError, match="max_increment"):
        SolverOptions(max_increment=0.0)


def test_unconverged_step_raises_with_state(packed60):
    gem = GemCell(packed60, SolverOptions(max_iter=1, max_cuts=0, tol=1e-12, path_steps=0))
    with pytest.raises(ConvergenceError) as info:
        gem.step([0, -2e-2, 0], (True, False, True), [-2e5, 0, 0])
    assert info.value.state.n_grains == 60 and info.value.residual > 1e-12


def test_post_peak_strain_driven_steps_converge_without_cuts(sheared):
    """Past the peak, strain-driven steps (as FE² drives its cells) in which Newton's method
    stalls are brought to equilibrium by pseudo-transient continuation (here alone: no explicit
    relaxation first), without step cuts (the former dogleg + dynamic relaxation needed cuts on
    steps 6-8), to the tolerance checked independently from the stored contact forces."""
    gem = sheared.copy()
    gem.options = SolverOptions(relax_steps=0)
    ptc = 0
    for _ in range(8):
        r = gem.step([4e-4, -1e-3, 0.0])
        assert r.substeps == 1
        assert r.residual < 1e-8
        cell = gem.cell()
        assert equilibrium_residual(cell) < 1e-8
        c = cell.contacts
        assert np.all(np.abs(c.ft) <= cell.material.tan_phi * np.abs(c.fn) * (1 + 1e-12))
        ptc += r.damped_iterations
    assert ptc > 0  # the continuation was needed
    assert gem.stress[1] / gem.stress[0] < 2.8  # the stress ratio is falling: past the peak


def test_relaxation_takes_newton_to_the_equilibrium_of_the_continuation(packed60):
    """Drained biaxial steps in which Newton's first iterations fail: the explicit relaxation
    (FIRE, no factorization) takes the cell near equilibrium and Newton finishes in a few
    iterations (measured: 3-5 against 20-29 with the continuation alone), to the same
    equilibrium as the continuation alone (stresses equal to 6e-10)."""
    gem = GemLaw.consolidated(packed60, 2e5).gem
    relaxed = 0
    for _ in range(6):
        args = ([0, -2.5e-3, 0], (True, False, True), [-2e5, 0, 0])
        with_relax, alone = gem.copy(), gem.copy()
        with_relax.options = SolverOptions()
        alone.options = SolverOptions(relax_steps=0)
        a, b = with_relax.trial(*args), alone.trial(*args)
        if a.relaxation_steps:
            relaxed += 1
            assert a.damped_iterations == 0 < b.damped_iterations
            assert a.iterations <= 6 < b.iterations
        np.testing.assert_allclose(a.stress, b.stress, rtol=0, atol=1e-7 * abs(b.stress).max())
        with_relax.commit()
        assert equilibrium_residual(with_relax.cell()) < 1e-8
        gem = with_relax
    assert relaxed >= 3


def test_warm_start_of_repeated_trials(packed60):
    """FE² Newton iterations repeat a step's trial with a slightly different increment: the warm
    start (the last trial corrected by its dU/dE) needs fewer iterations and finds the same
    equilibrium as a cold start (measured: 1 iteration against 6, stresses equal to 2e-15)."""
    de = np.array([1.5e-4, -1e-3, 0.0])
    warm = GemCell(packed60, SolverOptions(predictor=1))
    cold = GemCell(packed60, SolverOptions(predictor=0))
    warm.trial(de)
    rw = warm.trial(de * (1 + 1e-4))
    rc = cold.trial(de * (1 + 1e-4))
    assert rw.iterations <= 2 < rc.iterations
    np.testing.assert_allclose(rw.stress, rc.stress, rtol=0, atol=1e-9 * abs(rc.stress).max())
    np.testing.assert_allclose(rw.tangent, rc.tangent, rtol=0, atol=1e-7 * abs(rc.tangent).max())


def test_repeated_trials_reuse_the_last_factorization(packed60):
    """A repeated trial iterates on the factorization of the step's last converged trial before
    any of its own: the same equilibrium and the same exact tangent as without (measured: 1
    reused iteration and none factorized, against 1 factorized), and a new step (after a commit)
    or a copy never inherits it."""
    de = np.array([1.5e-4, -1e-3, 0.0])
    reuse = GemCell(packed60, SolverOptions(tol=1e-10))
    fresh = GemCell(packed60, SolverOptions(tol=1e-10, reuse_iter=0))
    for gem in (reuse, fresh):
        gem.trial(de)
    rr, rf = reuse.trial(de * (1 + 1e-2)), fresh.trial(de * (1 + 1e-2))
    assert rr.reused_iterations >= 1 and rr.iterations < rf.iterations and rf.reused_iterations == 0
    assert rr.residual < 1e-10 and rf.residual < 1e-10
    np.testing.assert_allclose(rr.stress, rf.stress, rtol=0, atol=1e-9 * abs(rf.stress).max())
    np.testing.assert_allclose(rr.tangent, rf.tangent, rtol=0, atol=1e-8 * abs(rf.tangent).max())
    assert reuse.copy().trial(de * (1 + 2e-4)).reused_iterations == 0
    reuse.commit()
    assert reuse.trial(de).reused_iterations == 0


def test_tangent_by_refinement_equals_a_fresh_factorization(packed60):
    """The converged state's tangent comes from iterative refinement on the factorization of
    Newton's last iteration (or of the step's last trial) where that reaches round-off, instead
    of a factorization of its own: it equals the tangent of a fresh factorization of the same
    state (a copy, which holds no factorization) to round-off (measured: 3e-16 relative)."""
    gem = GemCell(packed60, SolverOptions())
    opts = gem.options.core()
    de = np.array([1.5e-4, -1e-3, 0.0])
    mask, target = [False] * 3, np.zeros(3)
    core = gem._core
    refined = 0
    for e in (de, de * (1 + 1e-2), de * (1 + 1e-4)):
        rep = core.solve(e, mask, target, opts)
        assert rep.converged
        fresh = core.copy()
        again = fresh.solve(e, mask, target, opts)
        assert again.converged and not again.refined_tangent
        tangent = np.array(core.tangent)
        np.testing.assert_allclose(tangent, fresh.tangent, rtol=0, atol=1e-12 * abs(tangent).max())
        refined += rep.refined_tangent
    assert refined >= 2


def test_a_step_after_one_that_relaxed_starts_with_the_relaxation(packed60):
    """Where a step's first trial needed the explicit relaxation, the next step's first trial
    skips Newton's first iterations (the relaxation restarts from Newton's start anyway): the
    same equilibrium with fewer factorizations, and the flag is part of the saved state. Here
    Newton from that start converges too, by going on past its first iterations while each cuts
    the residual tenfold (measured: the skip 1 iteration after 93 relaxation steps, Newton 4
    and none; stresses equal to 4e-12)."""
    de = np.array([6e-4, -4e-3, 0.0])
    skip = GemCell(packed60, SolverOptions(relax_first=True))
    plain = GemCell(packed60, SolverOptions(relax_first=False))
    for _ in range(2):
        first = skip.step(de)
        plain.step(de)
    assert first.relaxation_steps >= 30 and skip._core.relax_first
    assert pickle.loads(pickle.dumps(skip))._core.relax_first
    rs, rp = skip.trial(de), plain.trial(de)
    assert rs.relaxation_steps >= 30
    assert rs.iterations < rp.iterations
    assert rs.residual < 1e-8 and rp.residual < 1e-8
    np.testing.assert_allclose(rs.stress, rp.stress, rtol=0, atol=1e-9 * abs(rp.stress).max())


def test_weakly_held_grains_do_not_spin(packed60):
    """Grains held by fewer than two contacts carry no force at equilibrium and their rotation
    is undetermined: the solver leaves it unchanged, and the cell stays in equilibrium (before
    the fix this test failed at its first step, r dθ = 4e-8 m on such a grain; a saved cell held
    7e6 rad on one)."""
    gem = GemLaw.consolidated(packed60, 2e5).gem
    weak_steps = 0
    for _ in range(10):
        r = gem.trial([0, -2.5e-3, 0], (True, False, True), [-2e5, 0, 0])
        f = gem.trial_fields()
        loaded = f["status"] != 0
        held = np.bincount(np.concatenate([f["i"][loaded], f["j"][loaded]]), minlength=len(f["fluctuation"]))
        weak = held < 2
        weak_steps += int(weak.any())
        np.testing.assert_array_equal(f["fluctuation"][weak, 2], 0.0)
        assert r.residual < 1e-8
        gem.commit()
        assert equilibrium_residual(gem.cell()) < 1e-8
    assert weak_steps > 0  # the test saw such grains


def test_grain_with_every_contact_sliding_takes_newton_steps(lattice):
    """A grain whose contacts all slide has no rotational stiffness, so Newton's linear step
    would spin it without bound (the old core's step for such a grain in a 400-grain cell was
    1e5 radii, and the solve fell back to 8 damped iterations here). Its rotation step is the
    exact root of its moment: the solve stays with Newton and converges quadratically, and the
    result is an independent equilibrium with the Coulomb limit held."""
    r, kn, overlap = 0.2e-3, 5e4, 0.2e-6
    mat = Material(kn=kn, kt=3.5e4)
    cell = lattice("hex", 4, 4, r, fn=-kn * overlap, spacing=2 * r - overlap, material=mat)
    c = cell.contacts
    mine = (c.i == 5) | (c.j == 5)
    assert mine.sum() == 6
    c.ft[mine] = 1.05 * mat.tan_phi * kn * overlap  # every contact of grain 5 beyond its limit
    gem = GemCell(cell)
    res = gem.trial(np.zeros(3))
    assert res.damped_iterations == 0 and res.iterations <= 4
    assert res.residual < 1e-8
    gem.commit()
    out = gem.cell()
    assert equilibrium_residual(out) < 1e-8
    assert np.all(np.abs(out.contacts.ft) <= mat.tan_phi * np.abs(out.contacts.fn) * (1 + 1e-12))
    # grain 5 turned back by about the excess tangential displacement, not by radii
    turned = abs(out.rotations[5] - cell.rotations[5]) * r
    assert 0 < turned < 10 * overlap


def test_predictor_does_not_spin_grains_whose_contacts_all_slide(packed60):
    """Such a grain has no rotational stiffness at the converged state, so K⁻¹B would predict an
    unbounded rotation for the next step's start (1e7 radii seen in a 400-grain cell; 2 radii
    per unit strain on this cell before the fix): its predicted rotation is zero instead."""
    gem = GemLaw.consolidated(packed60, 2e5).gem
    seen = 0
    for _ in range(12):
        gem.trial([0, -2.5e-3, 0], (True, False, True), [-2e5, 0, 0])
        f = gem.trial_fields()
        gem.commit()
        n, st = len(f["fluctuation"]), f["status"]
        stick = np.bincount(np.r_[f["i"][st == 1], f["j"][st == 1]], minlength=n)
        slip = np.bincount(np.r_[f["i"][st == 2], f["j"][st == 2]], minlength=n)
        free = (stick == 0) & (slip > 0)
        seen += int(free.sum())
        P = np.asarray(gem._core.predictor).reshape(n, 3, 3)
        np.testing.assert_array_equal(P[free, 2, :], 0.0)
        assert equilibrium_residual(gem.cell()) < 1e-8
    assert seen > 0  # the test met such grains


COLLAPSE = os.path.join(os.path.dirname(__file__), "data", "collapse200.npz")
# Strain increment at which the 200-grain cell of Gauss point 21 of the 4 x 8 FE² biaxial test
# (φ = 25°, σ3 = 0.2 MPa, step 14, sub-step 1/64) had no equilibrium within the continuation.
COLLAPSE_DE = [0.0001420913218202192, -7.182876232015727e-05, 2.5673536791504424e-05]


def test_collapse_settles_by_the_dissipative_relaxation():
    """A cell whose force chains collapse under a small strain increment (σyy drops by 4 %):
    Newton, the relaxation and the continuation find no equilibrium (residual 5e-2 after 200
    iterations); the dissipative relaxation (friction working step by step, as in DEM) settles
    it without a step cut (measured: 1888 dissipative steps, 0.9 s), in the equilibrium checked
    independently, within the friction limits, and within 1 % in σyy of where the same
    increment lands in 2 and 4 steps (measured: 0.02 % and 0.7 %; the collapsed cell has many
    nearby stable states, and a continuation substepped 5 times, with the relaxation at the
    time step of the dissipative one, landed 0.07 % away)."""
    cell = Cell.load(COLLAPSE)
    with pytest.raises(ConvergenceError):
        GemCell(cell, SolverOptions(path_steps=0, max_cuts=0)).trial(COLLAPSE_DE)
    gem = GemCell(cell, SolverOptions(max_cuts=0))
    r = gem.trial(COLLAPSE_DE)
    assert r.dissipative_steps > 0 and r.substeps == 1 and r.residual < 1e-8
    gem.commit()
    settled = gem.cell()
    assert equilibrium_residual(settled) < 1e-8
    c = settled.contacts
    assert np.all(np.abs(c.ft) <= settled.material.tan_phi * np.abs(c.fn) * (1 + 1e-12))
    for n in (2, 4):
        split = GemCell(cell)
        for _ in range(n):
            s = split.step(np.asarray(COLLAPSE_DE) / n)
        assert abs(r.stress[1] / s.stress[1] - 1) < 1e-2
    assert r.stress[1] > 1.03 * GemCell(cell).stress[1]  # the collapse: |σyy| fell by over 3 %


def test_a_repeated_collapse_can_skip_the_continuation():
    """Repeating the collapse's trial with a 5 % larger increment (as an FE² Newton iteration
    does): with the defaults the continuation from the last trial and the one from the committed
    state both fail (400 iterations) before the dissipative relaxation settles it;
    ``restart_first=False`` tries the dissipative relaxation before the continuation from the
    committed state, ``path_first`` starts with it, since the trial before needed it. The
    relaxation restarts from the same start in each case, so all three land in the same
    equilibrium, to the last bit (measured: 400, 200 and 0 iterations, 0.41, 0.23, 0.02 s)."""
    cell = Cell.load(COLLAPSE)
    de = np.asarray(COLLAPSE_DE)
    runs = {}
    for name, kw in (("default", {}), ("restart last", {"restart_first": False}), ("path first", {"path_first": True})):
        gem = GemCell(cell, SolverOptions(max_cuts=0, **kw))
        assert gem.trial(de).dissipative_steps > 0
        runs[name] = (gem.trial(1.05 * de), gem)
    (r0, g0), (r1, _), (r2, g2) = runs.values()
    assert r0.dissipative_steps > 0 and r0.iterations >= 2 * SolverOptions().max_iter
    assert r1.dissipative_steps > 0 and r1.iterations <= r0.iterations - SolverOptions().max_iter
    assert r2.dissipative_steps > 0 and r2.iterations < 10 and r2.residual < 1e-8
    for r in (r1, r2):
        np.testing.assert_array_equal(r.stress, r0.stress)
        np.testing.assert_array_equal(r.tangent, r0.tangent)
    g2.commit()
    assert equilibrium_residual(g2.cell()) < 1e-8


def pair_key(i, j, sx, sy):
    """One name for a pair and its image shift, whichever grain comes first."""
    return (i, j, sx, sy) if (i, sx, sy) <= (j, -sx, -sy) else (j, i, -sx, -sy)


def overlaps(cell):
    """Every overlapping pair of grains (i, j, image shift) of a periodic cell, by brute force
    over all pairs and the eight neighbouring images, with its overlap r_i + r_j - |l| [m]."""
    x, r, H = cell.centres, cell.radii, cell.hsize
    found = {}
    for sx in (-1, 0, 1):
        for sy in (-1, 0, 1):
            l = x[None, :, :] + (H @ [sx, sy])[None, None, :] - x[:, None, :]
            delta = r[:, None] + r[None, :] - np.linalg.norm(l, axis=2)
            for i, j in zip(*np.nonzero(delta > 0)):
                if not (i == j and sx == sy == 0):
                    found[pair_key(i, j, sx, sy)] = delta[i, j]
    return found


def test_contacts_that_close_during_a_solve_are_found(packed60):
    """A one-step consolidation from 0.2 to 5 MPa closes gaps of up to a third of a radius while
    Newton and the relaxation change the strain. The core visits only the pairs near contact
    and must redo its full pass as the others close (measured: a core that never redoes it
    misses 8 of the 146 contacts here). Every overlap found by brute force over all pairs and
    images is a contact with fn = -kn δ, and every contact overlaps."""
    gem = GemLaw.consolidated(packed60, 2e5).gem
    r = gem.step([0, 0, 0], (True, True, True), [-5e6, -5e6, 0])
    assert r.residual < 1e-8 and np.allclose(r.stress[:2], -5e6, rtol=1e-6)
    cell = gem.cell()
    c = cell.contacts
    loaded = {pair_key(i, j, s[0], s[1]): fn
              for i, j, s, fn in zip(c.i, c.j, np.rint(c.shift).astype(int), c.fn) if fn != 0.0}
    found = overlaps(cell)
    assert len(found) > 100 and set(found) == set(loaded)
    kn = cell.material.kn
    assert max(abs(loaded[k] / (-kn * d) - 1) for k, d in found.items()) < 1e-6


NEAR = os.path.join(os.path.dirname(__file__), "data", "collapse200_near.npz")
# The cell of Gauss point 109 of the same run at 0.3 MPa (step 20, sub-step 1/64): its increment
# starts within 1e-4 of equilibrium, and Newton and the continuation fail from there even after
# 8 step cuts (28 s).
NEAR_DE = [0.00016992175874236943, -8.675687039812272e-05, -4.6985071407932015e-06]


def test_collapse_that_starts_near_equilibrium_settles_too():
    """The dissipative relaxation runs to the tolerance itself, not to the relaxation's 1e-4
    hand-over, since here Newton fails from within 1e-4 (measured: 2106 dissipative steps,
    0.2 s, no cut)."""
    cell = Cell.load(NEAR)
    with pytest.raises(ConvergenceError):
        GemCell(cell, SolverOptions(path_steps=0, max_cuts=0)).trial(NEAR_DE)
    gem = GemCell(cell, SolverOptions(max_cuts=0))
    r = gem.trial(NEAR_DE)
    assert r.dissipative_steps > 0 and r.residual < 1e-8
    gem.commit()
    assert equilibrium_residual(gem.cell()) < 1e-8


CREEP = os.path.join(os.path.dirname(__file__), "data", "creep200.npz")
# The committed cell of Gauss point 16 of the 4 x 8 FE² biaxial test (φ = 25°, σ3 = 0.2 MPa,
# load step 20, sub-step 1/64) and the strain increment it stalled under.
CREEP_DE = [8.453381578294516e-08, -5.880932717506088e-08, 4.879395765128623e-08]


def test_a_cut_step_gives_the_dissipative_relaxation_more_steps():
    """A cell creeping at its limit: under a strain increment of 1e-7 neither the continuation
    nor 20000 dissipative steps settle it (residual 2e-7), and halving the increment halves
    the force that drives the creep, so it settles more slowly still. Each cut doubles the
    dissipative steps a solve may take (as it does its iterations): 3 cuts settle it
    (measured: 300000 dissipative steps in all, 8.5 s); with the steps held at 20000 they do
    not (nor did 8 cuts in the FE² run: 7.6e-8), and a cell whose relaxation used all its
    steps says so and which option gives it more. The settled state is checked independently."""
    cell = Cell.load(CREEP)
    base = SolverOptions()
    budgets = []
    solve = _core.GemCell.solve

    def run(fixed):
        def recording(core, de, mask, target, opts):
            if fixed:
                opts.path_steps = base.path_steps
            budgets.append((opts.path_steps, opts.max_iter))
            return solve(core, de, mask, target, opts)

        _core.GemCell.solve = recording
        try:
            gem = GemCell(cell, SolverOptions(max_cuts=3))
            return gem, gem.trial(CREEP_DE)
        finally:
            _core.GemCell.solve = solve

    with pytest.raises(ConvergenceError):
        run(fixed=True)
    budgets.clear()
    with pytest.raises(ConvergenceError, match=r"used all its 2000 steps.*path_steps=N"):
        GemCell(cell, SolverOptions(max_cuts=0, path_steps=2000)).trial(CREEP_DE)  # says what to do
    gem, r = run(fixed=False)
    assert r.substeps > 1 and r.residual < 1e-8
    assert all(p * base.max_iter == m * base.path_steps for p, m in budgets if m > 0)  # m = 0: a stress probe
    assert max(p for p, _ in budgets) == 8 * base.path_steps
    gem.commit()
    settled = gem.cell()
    assert equilibrium_residual(settled) < 1e-8
    c = settled.contacts
    assert np.all(np.abs(c.ft) <= settled.material.tan_phi * np.abs(c.fn) * (1 + 1e-12))
