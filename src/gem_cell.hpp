// Quasi-static granular element method (GEM) for a periodic cell of rigid disks.
//
// Unknowns of a load step, measured from the committed state: the periodic fluctuation
// increments of every grain (dux, duy, r*dtheta) and the macro strain increment
// e = (dexx, deyy, dgxy) (engineering shear). Grain centres move as
// x = (I + dE) x0 + du, the cell as H = (I + dE) H0. Contacts are linear springs kn, kt with
// Coulomb friction and cohesion (tension cut-off, broken for good), forces evaluated from the
// committed state with a return mapping. Static equilibrium is solved by Newton's method on
// the exact Jacobian and a line search; where Newton stalls (force chains buckling, grains
// rolling, contacts cycling between stick and slip), pseudo-transient continuation (implicit
// Euler of overdamped dynamics with a growing pseudo time step, which ends as Newton) carries
// the cell to the next stable state. Before the continuation, an explicit damped relaxation
// (FIRE) from the same start takes the cell near equilibrium at the cost of one force
// evaluation per step, and Newton finishes from there; the continuation is left for where the
// relaxation stalls (a slow rearrangement) or Newton still fails. Where the continuation fails
// too (a collapse, whose next stable state no single return mapping from the committed state
// reaches), a dissipative relaxation, whose friction works along its path as in DEM, settles the
// cell and Newton finishes. Grains whose loaded contacts all slide have no rotational
// stiffness; their rotation step in Newton and the continuation is the exact root of their
// moment instead of the linear step (see free_rotation_steps).
//
// Sign conventions follow yade_fe2/cell.py: (fn, ft) is the force on grain i by grain j in the
// (n, t) frame, n from i to the image of j, fn < 0 in compression; stresses tension-positive in
// Voigt order (xx, yy, xy).
#pragma once

#include <Eigen/Dense>
#include <Eigen/Sparse>
#include <array>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "sparse_lu.hpp"

namespace gem {

// A T that copies of its owner neither share nor inherit: a copy starts from T{} (caches).
template <class T>
class Scratch {
public:
    Scratch() : p_(std::make_unique<T>()) {}
    Scratch(const Scratch&) : Scratch() {}
    Scratch& operator=(const Scratch&) {
        reset();
        return *this;
    }
    T& operator*() { return *p_; }
    void reset() { p_ = std::make_unique<T>(); }

private:
    std::unique_ptr<T> p_;
};

using Vec2 = Eigen::Vector2d;
using Mat2 = Eigen::Matrix2d;
using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using VecX = Eigen::VectorXd;
using MatX = Eigen::MatrixXd;
using SpMat = Eigen::SparseMatrix<double>;

struct ContactLaw {
    double kn = 5.0e4;       // normal stiffness [N/m]
    double kt = 3.5e4;       // tangential stiffness [N/m]
    double tan_phi = 0.4663; // friction coefficient
    double cohesion = 0.0;   // cohesion of bonded contacts [N]
};

// A candidate pair (from the collider) with the committed state of its contact.
struct Pair {
    int i = 0, j = 0;
    int sx = 0, sy = 0;      // image shift of j
    double fn = 0.0, ft = 0.0;
    bool bonded = false;
    bool active = false;     // in contact in the committed state
};

enum Status : int { Open = 0, Stick = 1, Slip = 2 };

struct SolveOptions {
    double tol = 1e-8;          // relative unbalanced force and stress-control tolerance
    int max_iter = 200;         // Newton and pseudo-transient iterations of one solve
    int newton_iter = 3;        // Newton iterations before the relaxation and the continuation
    double regularization = 1e-10;  // diagonal added to K, relative to kn (rattlers, translation)
    double max_strain_iter = 1e-3;  // largest change of a stress-driven strain in one iteration
    double ptc_tau0 = 1.0;      // initial pseudo time step of the continuation
    double ptc_mass = 8.0;      // pseudo mass of every degree of freedom [kn + kt]
    double ptc_reject = 10.0;   // a pseudo-transient step raising the residual more is retried
    double ptc_max_move = 0.02; // largest grain move of one pseudo-transient step [mean radii]
    double newton_max_move = 4.0;  // largest grain move of one Newton step [mean radii]
    double max_closing = std::numeric_limits<double>::infinity();  // a converged state whose
                                // pairs may have closed more since the candidates were made
                                // (closing bound, m) fails: no refresh may widen them so far
    int ptc_stall = 10;         // steps without a new low residual before tau restarts
    int relax_steps = 3000;     // explicit relaxation steps where Newton stalls (0: none)
    double relax_tol = 1e-4;    // relative unbalanced force at which the relaxation hands over
    int path_steps = 20000;     // dissipative relaxation steps where the continuation fails
                                // too (0: none; see Cell::solve)
    int predictor = 2;          // Newton's start: 0 affine, 1 warm from the last converged
                                // solve of the step, 2 also the committed dU/dE (Cell::solve)
    int reuse_iter = 4;         // iterations on the last converged solve's factorization (0: none)
    bool relax_first = true;    // a step's first solve starts with the relaxation where the
                                // last step's did relax (Cell::relax_first)
    bool restart_first = true;  // the continuation from the committed state before the
                                // dissipative relaxation (else after it, where it fails)
    bool path_first = false;    // a repeated solve starts with the dissipative relaxation where
                                // the last converged solve needed it (Cell::solve)
};

struct SolveReport {
    bool converged = false;
    bool needs_refresh = false;  // grains moved beyond the candidate margin
    int iterations = 0;          // iterations with a factorization of their own
    int reused_iterations = 0;   // iterations on the last converged solve's factorization
    int damped_iterations = 0;   // pseudo-transient iterations among them (where Newton stalled)
    int relaxation_steps = 0;    // explicit relaxation steps (not counted as iterations)
    int dissipative_steps = 0;   // of which dissipative ones (a collapse: see Cell::solve)
    int factorizations = 0;      // sparse LU factorizations
    bool refined_tangent = false;  // the tangent by refinement on a nearby factorization
    double residual = 0.0;       // relative unbalanced force at exit
    double stress_residual = 0.0;
    std::string message;
    std::vector<double> history;  // relative unbalanced force after each iteration (< 0: rejected)
};

class Cell {
public:
    Cell(const Mat2& hsize, const MatX& centres, const VecX& radii, const VecX& rotations,
         const ContactLaw& law, double thickness);

    // Candidate pairs with their committed contact states (replaces the list).
    void set_pairs(const std::vector<Pair>& pairs);
    const std::vector<Pair>& pairs() const { return pairs_; }
    // Declares the candidate list complete for every pair closer than `margin` (surface gap)
    // in the committed state; motion is measured from here on.
    void set_margin(double margin);
    double margin() const { return margin_; }
    // Motion of the committed state since set_margin: the deformation gradient of the cell and
    // every grain's fluctuation displacement (N x 2). Part of the state that a saved cell must
    // keep, or the closing bound of its next solves would not cover that motion.
    const Mat2& motion_gradient() const { return F_since_; }
    const MatX& motion_fluctuation() const { return w_since_; }
    void set_motion(const Mat2& F_since, const MatX& w_since);

    // Solves one step from the committed state. Components k with stress_mask[k] are driven to
    // target[k] (Pa); the others take the strain increment de[k]. de of stress-driven components
    // is the initial guess. With opts.predictor >= 1, Newton starts from the fluctuation predicted
    // by the last converged solve of this step (its fluctuation plus its dU/dE times the change
    // of increment, if that change is at most half the increment: the macro Newton iterations
    // of FE²); else, with opts.predictor == 2, from the committed dU/dE times de; else from the
    // affine state. Such a repeated trial first iterates on the factorization of the last
    // converged solve (up to opts.reuse_iter linear solves, while each cuts the residual at least
    // fourfold; SolveReport::reused_iterations).
    // Solves of one step keep one stiffness pattern and factorization (see step_lu_).
    SolveReport solve(const Vec3& de, const std::array<bool, 3>& stress_mask, const Vec3& target,
                      const SolveOptions& opts);
    // Accepts the last converged solve as the committed state.
    void commit();

    // Results of the last solve (trial state).
    const Vec3& stress() const { return stress_; }
    const Vec3& strain_increment() const { return e_; }
    const Mat3& tangent() const { return tangent_; }  // dsigma/de at the trial state
    const VecX& fluctuation() const { return du_; }   // (3N): dux, duy, r*dtheta
    const std::vector<int>& status() const { return status_; }
    const VecX& trial_fn() const { return fn_; }
    const VecX& trial_ft() const { return ft_; }
    const std::vector<char>& trial_bonded() const { return bonded_; }
    VecX unbalanced() const { return force_; }
    // dU/dE = -K^-1 B (3N x 3) of the committed state (empty before the first commit), the
    // fluctuation predictor of a step. Part of the committed state (saved with it).
    const MatX& predictor() const { return predictor_; }
    void set_predictor(const MatX& p);
    // Whether the committed step's first solve needed the explicit relaxation (at least
    // kRelaxedSteps of its steps: Newton's first iterations failed, or, skipped, would
    // likely have): then, with opts.relax_first, the next step's first solve skips them and
    // starts with the relaxation, which restarts from Newton's start anyway. Part of the
    // committed state (saved with it).
    bool relax_first() const { return relax_first_; }
    void set_relax_first(bool v) { relax_first_ = v; }
    static constexpr int kRelaxedSteps = 30;

    // Committed state.
    const Mat2& hsize() const { return H_; }
    const MatX& centres() const { return x_; }
    const VecX& radii() const { return r_; }
    const VecX& rotations() const { return theta_; }
    const ContactLaw& law() const { return law_; }
    double thickness() const { return thickness_; }
    // Largest distance a pair may have closed since the last set_margin, for the trial state.
    double closing_bound() const { return closing_bound_; }

private:
    void evaluate(bool jacobian);
    // Branch vector of a pair (centre of i to the image of j) in the committed state.
    Vec2 committed_branch(const Pair& p) const {
        return x_.row(p.j).transpose() - x_.row(p.i).transpose() + H_ * Vec2(p.sx, p.sy);
    }
    // Makes the trial state the reference of the tangential return mapping (see path_ref_).
    void set_path_reference();
    void compute_closing_bound();
    // Replaces, in the step (d_u, d_e) of an iteration, the rotation of every grain that has
    // sliding contacts and no sticking one (its rotational stiffness is zero, so the linear step
    // spins it without bound) by the root of its moment sum_c clamp(T_c - kt x, -L_c, L_c), a
    // non-increasing piecewise-linear function of its rotation step x = r dtheta, where T_c is
    // each pair's trial tangential force after the rest of the step (linearized; the rotations
    // of other such grains count as zero) and L_c its friction limit; of a flat zero, the root
    // nearest to no rotation.
    void free_rotation_steps(VecX& d_u, const Vec3& d_e) const;

    int n_;
    Mat2 H_;
    MatX x_;
    VecX r_, theta_;
    ContactLaw law_;
    double thickness_;
    std::vector<Pair> pairs_;

    // Candidate bookkeeping: motion since the candidates were made.
    double margin_ = 0.0;
    Mat2 F_since_ = Mat2::Identity();
    MatX w_since_;  // fluctuation displacement since the candidates were made (N x 2)
    double rmax_ = 0.0;
    double closing_bound_ = 0.0;

    // Trial state of the current solve.
    VecX du_;
    Vec3 e_ = Vec3::Zero();
    VecX fn_, ft_;
    // Of the last evaluation with the Jacobian (free_rotation_steps uses them with it):
    VecX ft_trial_, ft_limit_;  // unclamped tangential trial force and friction limit per pair
    MatX slide_geometry_;       // per pair: tangent (2), stretch 1 - dl.n / d, branch l0 (2)
    std::vector<int> status_;
    std::vector<char> bonded_;
    VecX force_;          // unbalanced generalised forces (3N)
    std::vector<int> loaded_contacts_;  // loaded contacts of every grain (N)
    Vec3 stress_ = Vec3::Zero();
    double mean_force_ = 0.0;
    // -dG/dz of every loaded pair of the trial state, z = (ui, qi, uj, qj), G = (f, ft, -f, ft)
    // the forces on i and j: the pair's four 3 x 3 blocks of K, in pair order.
    struct PairStiffness {
        int pair;
        Eigen::Matrix<double, 6, 6> k;
    };
    std::vector<PairStiffness> stiff_;
    MatX B_;              // -dF/de (3N x 3)
    MatX Cs_;             // dSigma/du (3 x 3N)
    Mat3 Ce_ = Mat3::Zero();  // dSigma/de
    Mat3 tangent_ = Mat3::Zero();
    // Reference of the tangential return mapping of the trial state: the committed state, or,
    // once a dissipative relaxation has moved it (path_ref_), the last state on its path: its
    // strain and grain displacements (a pair's branch vector there is ref_F_ l0 + u_j - u_i of
    // ref_du_, evaluated where needed), per pair the tangential force, loaded and bonded flags.
    bool path_ref_ = false;
    Mat2 ref_F_ = Mat2::Identity();
    VecX ref_du_;
    VecX ref_ft_;
    std::vector<char> ref_loaded_, ref_bonded_;
    MatX predictor_;        // committed dU/dE
    MatX trial_predictor_;  // dU/dE of the last converged solve
    bool trial_valid_ = false;
    bool relax_first_ = false;    // see relax_first()
    bool first_relaxed_ = false;  // the first solve of this step relaxed (kRelaxedSteps)
    bool trial_dissipative_ = false;  // the last converged solve took the dissipative path
    // The stiffness pattern and factorization of the solves of one step (from commit to
    // commit): the pattern holds every pair loaded in them, and after a converged solve the
    // factorization is that of its final state or of one next to it (Newton's last iterate, or
    // the step's previous trial, on which the final tangent was refined). Not part of the
    // state: a copy, a new step and new pairs start without it, so results do not depend on
    // which solves a process has made.
    struct StepFactorization {
        SparseLU lu;
        SpMat pattern;
        std::vector<char> in_pattern;
        // Where K's values go in the pattern: per pair of it, for its blocks (i,i), (i,j),
        // (j,i), (j,j) and their three columns, the index of the block's first row; per degree
        // of freedom, its diagonal entry.
        std::vector<std::array<int, 12>> slots;
        std::vector<int> diagonal;
        bool converged = false;
    };
    Scratch<StepFactorization> step_lu_;
    // The pairs that can touch in trial states near that of the last full pass of evaluate()
    // (a Verlet list inside the candidates): those closer than `skin` there, and the bonded
    // ones. While no pair can have closed by half the skin since (twice the largest grain move
    // plus the strain change times the longest branch), evaluate() visits only these, in the
    // same order, so its results are those of a full pass to the last bit. Not part of the
    // state: a copy, a commit and new pairs start without it.
    struct NearPair {
        int c;         // index into pairs_
        Vec2 branch;   // committed branch vector (committed_branch)
        double reach;  // sum of radii
    };
    struct NearPairs {
        std::vector<NearPair> pairs;
        VecX du;            // fluctuation of the full pass
        Mat2 F;             // 1 + strain of the full pass
        double skin = 0.0;  // kNearSkin mean radii
        double lmax = 0.0;  // longest committed branch vector of a candidate
        bool valid = false;
    };
    static constexpr double kNearSkin = 0.1;
    Scratch<NearPairs> near_;
};

}  // namespace gem
