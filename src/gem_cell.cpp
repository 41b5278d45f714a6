// Quasi-static GEM periodic cell: contact evaluation, exact Jacobian, Newton / PTC solve and the
// statically condensed homogenized tangent. See gem_cell.hpp for the formulation.
#include "gem_cell.hpp"

#include "sparse_lu.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <type_traits>

namespace gem {

namespace {

Mat2 strain_matrix(const Vec3& e) {
    Mat2 E;
    E << e[0], 0.5 * e[2], 0.5 * e[2], e[1];
    return E;
}

}  // namespace

Cell::Cell(const Mat2& hsize, const MatX& centres, const VecX& radii, const VecX& rotations,
           const ContactLaw& law, double thickness)
    : n_(static_cast<int>(radii.size())), H_(hsize), x_(centres), r_(radii), theta_(rotations),
      law_(law), thickness_(thickness) {
    if (centres.rows() != n_ || centres.cols() != 2 || rotations.size() != n_)
        throw std::invalid_argument("centres must be (N, 2) and rotations (N,) for N radii");
    if (std::abs(H_.determinant()) <= 0.0) throw std::invalid_argument("degenerate cell vectors");
    if (!(law.kn > 0 && law.kt > 0 && thickness > 0 && law.tan_phi >= 0 && law.cohesion >= 0))
        throw std::invalid_argument("kn, kt, thickness must be > 0, tan_phi and cohesion >= 0");
    rmax_ = n_ ? r_.maxCoeff() : 0.0;
    w_since_ = MatX::Zero(n_, 2);
    du_ = VecX::Zero(3 * n_);
}

void Cell::set_pairs(const std::vector<Pair>& pairs) {
    for (const Pair& p : pairs)
        if (p.i < 0 || p.j < 0 || p.i >= n_ || p.j >= n_)
            throw std::invalid_argument("pair refers to a grain index outside 0..N-1");
    pairs_ = pairs;
    trial_valid_ = false;
    step_lu_.reset();
    near_.reset();
}

void Cell::set_margin(double margin) {
    margin_ = margin;
    F_since_.setIdentity();
    w_since_.setZero();
}

void Cell::set_motion(const Mat2& F_since, const MatX& w_since) {
    if (w_since.rows() != n_ || w_since.cols() != 2)
        throw std::invalid_argument("the fluctuation motion must be (N, 2)");
    if (!(F_since.allFinite() && w_since.allFinite() && F_since.determinant() > 0.0))
        throw std::invalid_argument("the motion must be finite, its deformation gradient of positive "
                                    "determinant");
    F_since_ = F_since;
    w_since_ = w_since;
}

void Cell::evaluate(bool jacobian) {
    const Mat2 F = Mat2::Identity() + strain_matrix(e_);
    const double V0 = std::abs(H_.determinant()) * thickness_;
    const double detF = F.determinant();
    const double V = V0 * detF;
    const double kn = law_.kn, kt = law_.kt, mu = law_.tan_phi;
    const std::size_t m = pairs_.size();

    NearPairs& nl = *near_;
    bool full = !nl.valid || static_cast<std::size_t>(fn_.size()) != m;
    if (!full) {
        double move = 0.0;
        for (int a = 0; a < n_; ++a)
            move = std::max(move, (du_.segment<2>(3 * a) - nl.du.segment<2>(3 * a)).squaredNorm());
        const double closing = 2.0 * std::sqrt(move) + (F - nl.F).norm() * nl.lmax;
        full = !(closing < 0.5 * nl.skin);
    }
    force_.setZero(3 * n_);
    loaded_contacts_.assign(n_, 0);
    if (full) {
        fn_.setZero(m);
        ft_.setZero(m);
        ft_trial_.setZero(m);
        ft_limit_.setZero(m);
        slide_geometry_.setZero(m, 5);
        status_.assign(m, Open);
        bonded_.assign(m, 0);
        nl.pairs.clear();
        nl.du = du_;
        nl.F = F;
        nl.skin = kNearSkin * (n_ ? r_.mean() : 0.0);
        nl.lmax = 0.0;
    }
    // Since the full pass only the near pairs were written: every visit below writes its pair,
    // an open one as open (`open`).
    Mat3 dS_de = Mat3::Zero();
    if (jacobian) {
        stiff_.clear();
        B_.setZero(3 * n_, 3);
        Cs_.setZero(3, 3 * n_);
    }
    // Sums over the loaded pairs, in pair order: stress times volume, force magnitudes, count.
    struct Sums {
        Vec3 S = Vec3::Zero();
        double f = 0.0;
        int loaded = 0;
    };
    Sums sums;

    // One pair's contribution, given its committed branch vector l0 and sum of radii (which
    // the near list keeps); the Jacobian's part compiled apart, out of the relaxation's path.
    auto visit = [&, F, kn, kt, mu](Sums& acc, std::size_t c, const Vec2& l0, double reach,
                                    auto with_jacobian) __attribute__((always_inline)) {
        constexpr bool want_jacobian = decltype(with_jacobian)::value;
        auto open = [&]() {
            fn_[c] = ft_[c] = 0.0;
            status_[c] = Open;
            bonded_[c] = 0;
            if constexpr (!want_jacobian) return;
            ft_trial_[c] = ft_limit_[c] = 0.0;
            slide_geometry_.row(c).setZero();
        };
        const Pair& p = pairs_[c];
        const int i = p.i, j = p.j;
        const Vec2 ui = du_.segment<2>(3 * i), uj = du_.segment<2>(3 * j);
        const double qi = du_[3 * i + 2], qj = du_[3 * j + 2];
        const Vec2 l = F * l0 + uj - ui;
        bool bonded = path_ref_ ? ref_bonded_[c] : p.bonded;
        if (full) {
            const double near = reach + nl.skin;
            if (p.bonded || bonded || l.squaredNorm() < near * near) {
                nl.pairs.push_back({static_cast<int>(c), l0, reach});
            }
            nl.lmax = std::max(nl.lmax, l0.norm());
        }
        if (!bonded && l.squaredNorm() >= reach * reach) {
            if (!full) open();
            return;
        }
        const double d = l.norm();
        const Vec2 n = l / d;
        const Vec2 t(-n[1], n[0]);
        const double delta = reach - d;

        const double fn = -kn * delta;
        double ft0, dut;
        Vec2 dl;
        if (path_ref_) {
            ft0 = ref_loaded_[c] ? ref_ft_[c] : 0.0;
            dl = l - (ref_F_ * l0 + ref_du_.segment<2>(3 * j) - ref_du_.segment<2>(3 * i));
            dut = dl.dot(t) - (qi - ref_du_[3 * i + 2]) - (qj - ref_du_[3 * j + 2]);
        } else {
            ft0 = p.active ? p.ft : 0.0;
            dl = l - l0;
            dut = dl.dot(t) - qi - qj;
        }
        const double ft_trial = ft0 + kt * dut;
        if (bonded) {
            const double c_ = law_.cohesion;
            const bool tension_break = fn > 0.0 && fn * fn + ft_trial * ft_trial > c_ * c_;
            const bool shear_break = std::abs(ft_trial) > -fn * mu + c_;
            if (tension_break || shear_break) {
                bonded = false;
                if (delta <= 0.0) {
                    if (!full) open();
                    return;
                }
            }
        }
        const double limit = -fn * mu + (bonded ? law_.cohesion : 0.0);
        const bool slip = std::abs(ft_trial) > limit;
        const double sgn = ft_trial >= 0.0 ? 1.0 : -1.0;
        const double ft = slip ? sgn * limit : ft_trial;

        fn_[c] = fn;
        ft_[c] = ft;
        status_[c] = slip ? Slip : Stick;
        bonded_[c] = bonded;
        const Vec2 f = fn * n + ft * t;
        acc.f += std::sqrt(fn * fn + ft * ft);
        ++acc.loaded;
        ++loaded_contacts_[i];
        ++loaded_contacts_[j];

        force_.segment<2>(3 * i) += f;
        force_[3 * i + 2] += ft;
        force_.segment<2>(3 * j) -= f;
        force_[3 * j + 2] += ft;
        acc.S += Vec3(f[0] * l[0], f[1] * l[1], 0.5 * (f[0] * l[1] + f[1] * l[0]));

        if constexpr (!want_jacobian) return;
        ft_trial_[c] = ft_trial;
        ft_limit_[c] = limit;
        slide_geometry_.row(c) << t[0], t[1], 1.0 - dl.dot(n) / d, l0[0], l0[1];
        // Derivatives through the branch vector l.
        const Eigen::RowVector2d dfn_dl = kn * n.transpose();
        const double stretch = 1.0 - dl.dot(n) / d;
        Eigen::RowVector2d dft_dl;
        double dft_dq;
        if (slip) {
            dft_dl = -sgn * mu * dfn_dl;
            dft_dq = 0.0;
        } else {
            dft_dl = kt * stretch * t.transpose();
            dft_dq = -kt;
        }
        const Mat2 Df_l = n * dfn_dl + (fn / d) * (t * t.transpose()) + t * dft_dl
                          - (ft / d) * (n * t.transpose());
        const Vec2 df_q = t * dft_dq;

        Eigen::Matrix<double, 2, 6> df_dz;
        df_dz << -Df_l, df_q, Df_l, df_q;
        Eigen::Matrix<double, 1, 6> dft_dz;
        dft_dz << -dft_dl, dft_dq, dft_dl, dft_dq;
        PairStiffness& ps = stiff_.emplace_back();
        ps.pair = static_cast<int>(c);
        ps.k << -df_dz, -dft_dz, df_dz, -dft_dz;

        Eigen::Matrix<double, 2, 3> L;
        L << l0[0], 0.0, 0.5 * l0[1], 0.0, l0[1], 0.5 * l0[0];
        const Eigen::Matrix<double, 2, 3> df_de = Df_l * L;
        const Eigen::RowVector3d dft_de = dft_dl * L;
        B_.block<2, 3>(3 * i, 0) -= df_de;
        B_.row(3 * i + 2) -= dft_de;
        B_.block<2, 3>(3 * j, 0) += df_de;
        B_.row(3 * j + 2) -= dft_de;

        Eigen::Matrix<double, 3, 2> Af, Al;
        Af << l[0], 0.0, 0.0, l[1], 0.5 * l[1], 0.5 * l[0];
        Al << f[0], 0.0, 0.0, f[1], 0.5 * f[1], 0.5 * f[0];
        const Eigen::Matrix<double, 3, 6> ds_dz = Af * df_dz;
        Cs_.block<3, 2>(0, 3 * i) += ds_dz.block<3, 2>(0, 0) - Al;
        Cs_.col(3 * i + 2) += ds_dz.col(2);
        Cs_.block<3, 2>(0, 3 * j) += ds_dz.block<3, 2>(0, 3) + Al;
        Cs_.col(3 * j + 2) += ds_dz.col(5);
        dS_de += Af * df_de + Al * L;
    };
    auto visit_all = [&](auto with_jacobian) {
        // The sums are a local of the loop, not captured by `visit`, so that the compiler keeps
        // them in registers (no store through a captured reference per pair).
        Sums acc;
        if (full) {
            for (std::size_t c = 0; c < m; ++c) {
                const Pair& p = pairs_[c];
                visit(acc, c, committed_branch(p), r_[p.i] + r_[p.j], with_jacobian);
            }
            nl.valid = true;
        } else {
            for (const NearPair& q : nl.pairs)
                visit(acc, static_cast<std::size_t>(q.c), q.branch, q.reach, with_jacobian);
        }
        sums = acc;
    };
    if (jacobian) visit_all(std::true_type{});
    else visit_all(std::false_type{});

    stress_ = sums.S / V;
    mean_force_ = sums.loaded ? sums.f / sums.loaded : 0.0;
    if (jacobian) {
        Cs_ /= V;
        const Eigen::RowVector3d dV_de = V0 * Eigen::RowVector3d(F(1, 1), F(0, 0), -0.5 * e_[2]);
        Ce_ = dS_de / V - stress_ * dV_de / V;
    }
    trial_valid_ = true;
}

void Cell::set_path_reference() {
    const std::size_t m = pairs_.size();
    ref_F_ = Mat2::Identity() + strain_matrix(e_);
    ref_du_ = du_;
    ref_ft_ = ft_;
    ref_loaded_.resize(m);
    for (std::size_t c = 0; c < m; ++c) ref_loaded_[c] = status_[c] != Open;
    ref_bonded_ = bonded_;
    path_ref_ = true;
}

void Cell::free_rotation_steps(VecX& d_u, const Vec3& d_e) const {
    std::vector<int> nstick(n_, 0);
    std::vector<std::vector<int>> sliding(n_);
    for (std::size_t c = 0; c < pairs_.size(); ++c) {
        const int i = pairs_[c].i, j = pairs_[c].j;
        if (status_[c] == Stick || i == j) {  // a grain touching its own image is left alone
            ++nstick[i];
            ++nstick[j];
        } else if (status_[c] == Slip) {
            sliding[i].push_back(static_cast<int>(c));
            sliding[j].push_back(static_cast<int>(c));
        }
    }
    auto is_free = [&](int a) { return nstick[a] == 0 && !sliding[a].empty(); };
    const double kt = law_.kt;
    const Mat2 dE = strain_matrix(d_e);
    VecX T = ft_trial_;
    for (std::size_t c = 0; c < pairs_.size(); ++c) {
        const int i = pairs_[c].i, j = pairs_[c].j;
        if (status_[c] != Slip || !(is_free(i) || is_free(j))) continue;
        const auto g = slide_geometry_.row(c);
        const Vec2 t(g[0], g[1]), l0(g[3], g[4]);
        const Vec2 dl = dE * l0 + d_u.segment<2>(3 * j) - d_u.segment<2>(3 * i);
        T[c] += kt * g[2] * t.dot(dl);
        if (!is_free(i)) T[c] -= kt * d_u[3 * i + 2];
        if (!is_free(j)) T[c] -= kt * d_u[3 * j + 2];
    }
    std::vector<double> breaks;
    std::vector<std::pair<int, double>> steps;
    for (int a = 0; a < n_; ++a) {
        if (!is_free(a)) continue;
        const std::vector<int>& cs = sliding[a];
        auto moment = [&](double x) {
            double M = 0.0;
            for (int c : cs) M += std::clamp(T[c] - kt * x, -ft_limit_[c], ft_limit_[c]);
            return M;
        };
        // Walk from x = 0 over the kinks (T_c -+ L_c) / kt towards the sign change of M; M is
        // linear between kinks.
        breaks.assign(1, 0.0);
        for (int c : cs) {
            breaks.push_back((T[c] - ft_limit_[c]) / kt);
            breaks.push_back((T[c] + ft_limit_[c]) / kt);
        }
        std::sort(breaks.begin(), breaks.end());
        const double m0 = moment(0.0);
        const double dir = m0 > 0.0 ? 1.0 : -1.0;
        double x = 0.0, xa = 0.0, ma = m0;
        if (m0 != 0.0) {
            const int nb = static_cast<int>(breaks.size());
            for (int k = 0; k < nb; ++k) {
                const double b = dir > 0.0 ? breaks[k] : breaks[nb - 1 - k];
                if (dir * (b - xa) <= 0.0) continue;
                const double mb = moment(b);
                if (dir * mb <= 0.0) {
                    x = ma == mb ? xa : xa + (b - xa) * ma / (ma - mb);
                    break;
                }
                xa = b;
                ma = mb;
                x = b;
            }
        }
        steps.emplace_back(a, x);
    }
    for (const auto& [a, x] : steps) d_u[3 * a + 2] = x;
}

void Cell::compute_closing_bound() {
    const Mat2 Fs = Mat2::Identity() + strain_matrix(e_);
    const Mat2 Ftot = Fs * F_since_;
    double w2max = 0.0;  // sqrt is monotonic: the root of the largest square is the largest norm
    for (int a = 0; a < n_; ++a) {
        const Vec2 w = Fs * w_since_.row(a).transpose() + du_.segment<2>(3 * a);
        w2max = std::max(w2max, w.squaredNorm());
    }
    const double wmax = std::sqrt(w2max);
    const double g = (Ftot - Mat2::Identity()).operatorNorm();
    closing_bound_ = g < 1.0 ? 2.0 * wmax + g * (2.0 * rmax_ + margin_) / (1.0 - g)
                             : std::numeric_limits<double>::infinity();
}

SolveReport Cell::solve(const Vec3& de, const std::array<bool, 3>& stress_mask, const Vec3& target,
                        const SolveOptions& opts) {
    SolveReport rep;
    const int ndof = 3 * n_;
    // Force scale of an unloaded cell: below it, unbalanced forces are round-off.
    const double tiny_force = law_.kn * (n_ ? r_.mean() : 1.0) * 1e-6;
    StepFactorization& sf = *step_lu_;
    // A repeated trial of the step (a macro Newton iteration of FE²) starts from the last one.
    const bool repeated = opts.predictor >= 1 && trial_valid_ && trial_predictor_.rows() == ndof &&
                          (de - e_).norm() <= 0.5 * de.norm();
    const bool near_factorization = repeated && sf.converged;  // that of a nearby state
    const bool reuse = near_factorization && opts.reuse_iter > 0;
    sf.converged = false;
    if (repeated)
        du_ += trial_predictor_ * (de - e_);
    else if (opts.predictor >= 2 && predictor_.rows() == ndof)
        du_ = predictor_ * de;
    else
        du_.setZero(ndof);
    e_ = de;
    path_ref_ = false;
    const VecX du_start = du_;
    evaluate(true);
    const std::array<bool, 3> no_mask = {false, false, false};
    // Largest change of a stress-driven strain in one iteration: twice the driven strain
    // increment, or max_strain_iter when every component is stress-driven.
    double strain_cap = 0.0;
    for (int k = 0; k < 3; ++k)
        if (!stress_mask[k]) strain_cap = std::max(strain_cap, 2.0 * std::abs(de[k]));
    strain_cap = strain_cap > 0.0 ? std::min(strain_cap, opts.max_strain_iter) : opts.max_strain_iter;

    // Scales fixed for the whole solve, so that a state whose contacts all opened cannot look
    // balanced to the line search; convergence is judged on the current mean contact force.
    const double fscale0 = std::max(mean_force_, tiny_force);
    double sscale = 0.0;
    for (int k = 0; k < 3; ++k)
        if (stress_mask[k]) sscale = std::max(sscale, std::abs(target[k]));
    sscale = std::max({sscale, stress_.cwiseAbs().maxCoeff(), 1e-300});
    double rf = 0.0, rs = 0.0, merit = 0.0;
    auto measure = [&]() {
        const double fmax = ndof ? force_.cwiseAbs().maxCoeff() : 0.0;
        rf = fmax / std::max(mean_force_, tiny_force);
        rs = 0.0;
        for (int k = 0; k < 3; ++k)
            if (stress_mask[k]) rs = std::max(rs, std::abs(stress_[k] - target[k]) / sscale);
        // The line search merit is the squared 2-norm of the unbalanced forces (a Newton
        // direction always descends it); the searches add the squared stress error rs.
        merit = force_.squaredNorm() / (fscale0 * fscale0);
    };
    measure();

    SparseLU& lu = sf.lu;
    SpMat K(ndof, ndof);
    const double reg = opts.regularization * law_.kn;
    // Factorizes the stiffness K = -dF/du (+ regularization, + `shift` on the diagonal) at the
    // trial state.
    // The matrix pattern holds the blocks of every pair that has been in contact in the solves
    // of this step, open now or not, so that it settles after a few iterations and the
    // factorization keeps its analysis and pivots from then on.
    if (sf.in_pattern.size() != pairs_.size() || sf.pattern.rows() != ndof) {
        sf.in_pattern.assign(pairs_.size(), 0);
        sf.pattern.resize(ndof, ndof);
    }
    SpMat& pattern = sf.pattern;
    std::vector<char>& in_pattern = sf.in_pattern;
    auto update_pattern = [&]() {
        bool grown = pattern.nonZeros() == 0;
        for (std::size_t c = 0; c < pairs_.size(); ++c)
            if (status_[c] != Open && !in_pattern[c]) in_pattern[c] = 1, grown = true;
        if (!grown) return;
        std::vector<Eigen::Triplet<double>> zeros;
        zeros.reserve(ndof + 36 * pairs_.size());
        for (int a = 0; a < ndof; ++a) zeros.emplace_back(a, a, 0.0);
        for (std::size_t c = 0; c < pairs_.size(); ++c) {
            if (!in_pattern[c]) continue;
            const int ij[2] = {3 * pairs_[c].i, 3 * pairs_[c].j};
            for (int a : ij)
                for (int b : ij)
                    for (int r = 0; r < 3; ++r)
                        for (int q = 0; q < 3; ++q) zeros.emplace_back(a + r, b + q, 0.0);
        }
        pattern.setFromTriplets(zeros.begin(), zeros.end());
        const int* outer = pattern.outerIndexPtr();
        const int* inner = pattern.innerIndexPtr();
        auto slot = [&](int row, int col) {
            const int* column = inner + outer[col];
            return static_cast<int>(std::lower_bound(column, inner + outer[col + 1], row) - inner);
        };
        sf.slots.resize(pairs_.size());
        for (std::size_t c = 0; c < pairs_.size(); ++c) {
            if (!in_pattern[c]) continue;
            const int ij[2] = {3 * pairs_[c].i, 3 * pairs_[c].j};
            for (int bi = 0; bi < 2; ++bi)
                for (int bj = 0; bj < 2; ++bj)
                    for (int q = 0; q < 3; ++q) sf.slots[c][6 * bi + 3 * bj + q] = slot(ij[bi], ij[bj] + q);
        }
        sf.diagonal.resize(ndof);
        for (int a = 0; a < ndof; ++a) sf.diagonal[a] = slot(a, a);
    };
    // K = -dF/du, + regularization and `shift` on the diagonal, scattered into the pattern in
    // pair order (the sums of a matrix assembled from triplets, to the last bit).
    auto assemble = [&](double shift) {
        update_pattern();
        if (K.nonZeros() != pattern.nonZeros()) K = pattern;
        double* v = K.valuePtr();
        std::fill(v, v + K.nonZeros(), 0.0);
        for (const PairStiffness& ps : stiff_) {
            const std::array<int, 12>& sl = sf.slots[ps.pair];
            for (int a = 0; a < 6; ++a)
                for (int b = 0; b < 6; ++b) {
                    const double x = ps.k(a, b);
                    if (x != 0.0) v[sl[6 * (a / 3) + 3 * (b / 3) + b % 3] + a % 3] += x;
                }
        }
        for (int a = 0; a < ndof; ++a) v[sf.diagonal[a]] += reg + shift;
    };
    // lu holds a factorization without a shift, of this solve or of a state near its start
    bool factorized = near_factorization;
    bool assembled = false;  // K is that of the current state, without a shift
    auto factorize = [&](double shift) {
        if (!(assembled && shift == 0.0)) assemble(shift);
        assembled = false;
        ++rep.factorizations;
        const bool done = lu.factorize(K);
        factorized = done && shift == 0.0;
        return done;
    };
    MatX kinv_b;  // K^-1 B of the last newton_step
    // Condensed tangent Chat = Ce - Cs K^-1 B at the factorized state, and the Newton step for
    // the components in `mask` driven to their targets (the others keep their strain).
    // `damping` (pseudo-transient steps) adds damping x the affine stiffness to the diagonal of
    // the stress-driven strains, as the pseudo mass does for the grains.
    auto newton_step = [&](const std::array<bool, 3>& mask, VecX& d_u, Vec3& d_e, double damping = 0.0) {
        MatX rhs(ndof, 4);
        rhs.col(0) = force_;
        rhs.rightCols(3) = B_;
        const MatX X = lu.solve(rhs);
        kinv_b = X.rightCols(3);
        const Mat3 Chat = Ce_ - Cs_ * X.rightCols(3);
        const Vec3 sF = Cs_ * X.col(0);
        d_e.setZero();
        std::vector<int> fr;
        for (int k = 0; k < 3; ++k)
            if (mask[k]) fr.push_back(k);
        if (!fr.empty()) {
            const int nf = static_cast<int>(fr.size());
            MatX A(nf, nf);
            VecX b(nf);
            for (int a = 0; a < nf; ++a) {
                b[a] = target[fr[a]] - stress_[fr[a]] - sF[fr[a]];
                for (int c = 0; c < nf; ++c) A(a, c) = Chat(fr[a], fr[c]);
                A(a, a) += damping * std::abs(Ce_(fr[a], fr[a]));
            }
            const VecX x = A.fullPivLu().solve(b);
            for (int a = 0; a < nf; ++a) d_e[fr[a]] = x[a];
            const double de_max = d_e.cwiseAbs().maxCoeff();
            if (de_max > strain_cap) {
                // Trust region on the macro strain: near a peak the condensed tangent is nearly
                // singular and a full step would tear the packing open.
                d_e *= strain_cap / de_max;
            }
        }
        d_u = X.col(0) - X.rightCols(3) * d_e;
        free_rotation_steps(d_u, d_e);
        return Chat;
    };
    // The largest grain displacement of a step d_u.
    auto largest_move = [&](const VecX& d_u) {
        double move = 0.0;
        for (int a = 0; a < n_; ++a) move = std::max(move, d_u.segment<2>(3 * a).norm());
        return move;
    };
    // One Newton iteration on the unbalanced forces and the stress errors of `mask`, with
    // backtracking; false if no step length reduces the residual (state left unchanged).
    auto newton_iteration = [&](const std::array<bool, 3>& mask) {
        ++rep.iterations;
        if (!factorize(0.0)) return false;
        VecX d_u(ndof);
        Vec3 d_e;
        newton_step(mask, d_u, d_e);
        // A grain held by next to nothing (a grazing or sliding contact, the regularization)
        // can get an arbitrarily long step, and the line search would accept it once the grain
        // has left its contacts: the step is shortened so that no grain moves further than
        // newton_max_move mean radii.
        const double move = largest_move(d_u);
        const double max_move = opts.newton_max_move * (n_ ? r_.mean() : 1.0);
        if (move > max_move) {
            d_u *= max_move / move;
            d_e *= max_move / move;
        }
        const VecX du_old = du_;
        const Vec3 e_old = e_;
        const double merit_old = merit + rs * rs;
        for (double alpha = 1.0; alpha >= 1.0 / 64; alpha *= 0.5) {
            du_ = du_old + alpha * d_u;
            e_ = e_old + alpha * d_e;
            evaluate(true);
            measure();
            if (merit + rs * rs < merit_old) {
                rep.history.push_back(rf);
                return true;
            }
        }
        du_ = du_old;
        e_ = e_old;
        evaluate(true);
        measure();
        rep.history.push_back(-rf);  // negative: the step was rejected
        return false;
    };
    // Pseudo-transient continuation (Kelley & Keyes 1998) on the grains and the stress-driven
    // strains of `mask`, for where Newton's method stalls (a force chain buckles, a grain rolls
    // off, contacts cycle between stick and slip): iterations (K + M/tau) d = F with full steps,
    // M = ptc_mass (kn + kt) on every degree of freedom. A small tau is implicit Euler of the
    // overdamped dynamics M du/dt = F, which settles in a stable equilibrium; tau grows as the
    // residual falls (switched evolution relaxation, tau <- tau |r_old| / |r_new|, at least x2
    // and at most x10 per accepted step; shrinks with the same ratio when the residual rises),
    // so that the iteration becomes Newton's method near the solution. A step that moves a
    // grain more than ptc_max_move mean radii, raises the residual more than ptc_reject times,
    // or whose matrix cannot be factorized is retried with tau / 4. When the residual has not
    // reached a new low in ptc_stall steps at a Newton-like tau (contact states cycling), tau
    // restarts from tau0. False when out of iterations, when tau collapses, or when grains move
    // beyond the candidate margin (rep.needs_refresh).
    auto ptc = [&](const std::array<bool, 3>& mask, int max_iter) {
        const double tau0 = opts.ptc_tau0, tau_min = 1e-6 * tau0, tau_newton = 1e4 * tau0;
        const double max_move = opts.ptc_max_move * (n_ ? r_.mean() : 1.0);
        const double mass = opts.ptc_mass * (law_.kn + law_.kt);
        double tau = tau0;
        double norm = std::sqrt(merit + rs * rs);
        double best = norm;
        int stalled = 0;
        VecX d_u(ndof);
        Vec3 d_e;
        while (!(rf < opts.tol && rs < opts.tol)) {
            if (rep.iterations >= max_iter) return false;
            ++rep.iterations;
            ++rep.damped_iterations;
            bool accepted = false;
            double norm_new = norm;
            if (factorize(mass / tau)) {
                newton_step(mask, d_u, d_e, mass / tau / (law_.kn + law_.kt));
                const double move = largest_move(d_u);
                if (move <= max_move) {
                    const VecX du_old = du_;
                    const Vec3 e_old = e_;
                    du_ += d_u;
                    e_ += d_e;
                    evaluate(true);
                    measure();
                    norm_new = std::sqrt(merit + rs * rs);
                    accepted = std::isfinite(norm_new) && norm_new <= opts.ptc_reject * norm;
                    if (!accepted) {
                        du_ = du_old;
                        e_ = e_old;
                        evaluate(true);
                        measure();
                    }
                }
            }
            if (!accepted) {
                rep.history.push_back(-rf);  // negative: the step was rejected
                tau *= 0.25;
                if (tau < tau_min) return false;
                continue;
            }
            rep.history.push_back(rf);
            compute_closing_bound();
            if (closing_bound_ >= margin_) {
                rep.needs_refresh = true;  // beyond the candidates: YADE must refresh them
                rep.message = "grains moved beyond the candidate margin";
                return false;
            }
            const double ratio = norm / std::max(norm_new, 1e-300);
            tau *= ratio < 1.0 ? ratio : std::clamp(ratio, 2.0, 10.0);
            norm = norm_new;
            if (norm < best) {
                best = norm;
                stalled = 0;
            } else if (++stalled >= opts.ptc_stall && tau > tau_newton) {
                tau = tau0;
                stalled = 0;
            }
        }
        return true;
    };

    // Counts, into `n`, the contacts of every grain whose status passes `keep`.
    auto per_grain = [&](auto keep, std::vector<int>& n) {
        n.assign(n_, 0);
        for (std::size_t c = 0; c < pairs_.size(); ++c)
            if (keep(status_[c])) ++n[pairs_[c].i], ++n[pairs_[c].j];
    };
    // Explicit damped relaxation of the grains (FIRE, Bitzek et al. 2006, in the semi-implicit
    // form of Guenole et al. 2020) on the residual of the step, with the stress-driven strains of
    // `mask` relaxed towards their targets on the affine stiffness. The mass of every degree of
    // freedom bounds its stiffness row (Gershgorin, from the grain's loaded contacts), so no
    // frequency exceeds 1 and steps up to dt = 2, the leapfrog limit, are stable: dt_max = 2
    // (against 1, the 200-grain biaxial of validation/gem_vs_dem.py took 4.0, 2.6, 3.0 s against
    // 4.4, 3.2, 3.6 s, with the same agreement with DEM before the peak), except on a
    // dissipative path, which keeps 1 to follow its DEM-like path more closely. A step costs
    // one evaluation of the contact forces and no factorization. It takes the cell to near the
    // next equilibrium (relative unbalanced force below `goal`), where Newton takes over. It
    // stops early after max_steps, after `stall_steps` steps that did not halve the residual (a
    // slow rearrangement, which the continuation crosses in fewer, implicit steps; 300: on the
    // 200-grain biaxial to 10 %, seeds 1-4, 100, 1000 and 3000 took 1.37, 1.09 and 1.59 times
    // as long), or when grains move beyond the candidate margin (rep.needs_refresh). With
    // `path`, the relaxation is dissipative: every step's tangential return mapping starts from
    // the state before that step (set_path_reference), as in DEM, instead of from the committed
    // state, so sliding does work against friction along the path and the cell settles (no
    // stall stop then).
    auto relax = [&](const std::array<bool, 3>& mask, int max_steps, double goal, bool path) {
        const double dt_max = path ? 1.0 : 2.0, beta = 0.5;
        const int stall_steps = path ? max_steps : 300;
        const double kn = law_.kn, kt = law_.kt;
        const double m_u = 2.5 * (1.0 + law_.tan_phi) * kn + 4.5 * kt, m_q = 5.0 * kt;
        const Vec3 ce = Ce_.diagonal().cwiseAbs();
        VecX v = VecX::Zero(ndof), mass(ndof), acc(ndof);
        double dt = 0.5 * dt_max, alpha = 0.1;
        int positive = 0;
        double best = std::max(rf, rs);
        int since_best = 0;
        for (int s = 0; s < max_steps; ++s) {
            if (rf < goal && rs < goal) return;
            if (std::max(rf, rs) < 0.5 * best) {
                best = std::max(rf, rs);
                since_best = 0;
            } else if (++since_best > stall_steps) {
                return;
            }
            if (path) set_path_reference();
            for (int a = 0; a < n_; ++a) {
                mass[3 * a] = mass[3 * a + 1] = (loaded_contacts_[a] + 1) * m_u;
                mass[3 * a + 2] = (loaded_contacts_[a] + 1) * m_q;
            }
            if (force_.dot(v) >= 0.0) {
                if (++positive > 5) {
                    dt = std::min(1.1 * dt, dt_max);
                    alpha *= 0.99;
                }
            } else {
                positive = 0;
                du_ -= 0.5 * dt * v;
                v.setZero();
                dt = std::max(0.5 * dt, 0.02 * dt_max);
                alpha = 0.1;
            }
            acc = force_.cwiseQuotient(mass);
            v += dt * acc;
            const double vn = std::sqrt(v.cwiseProduct(mass).dot(v));
            const double an = std::sqrt(acc.cwiseProduct(mass).dot(acc));
            if (an > 0.0) v = (1.0 - alpha) * v + (alpha * vn / an) * acc;
            du_ += dt * v;
            for (int k = 0; k < 3; ++k)
                if (mask[k] && ce[k] > 0.0)
                    e_[k] += std::clamp(beta * (target[k] - stress_[k]) / ce[k], -0.1 * strain_cap,
                                        0.1 * strain_cap);
            ++rep.relaxation_steps;
            evaluate(false);
            measure();
            compute_closing_bound();
            if (closing_bound_ >= margin_) {
                rep.needs_refresh = true;
                rep.message = "grains moved beyond the candidate margin";
                return;
            }
        }
    };

    // Monolithic Newton on grains and stress-driven strains together: true at equilibrium, false
    // once `limit` iterations are spent in all or no step length reduces the residual.
    // Past `limit`, it goes on while each iteration cuts the residual tenfold (it is converging:
    // the relaxation would restart from its start), within opts.max_iter.
    auto newton = [&](int limit) {
        double last = std::numeric_limits<double>::infinity();
        while (true) {
            if (rf < opts.tol && rs < opts.tol) return true;
            const double now = std::max(rf, rs);
            if (rep.iterations >= opts.max_iter || (rep.iterations >= limit && !(now <= 0.1 * last)))
                return false;
            last = now;
            if (!newton_iteration(stress_mask)) return false;
        }
    };

    // Iterations on the factorization of the last converged trial of this step, whose state a
    // repeated trial starts next to: a linear solve each, kept while each cuts the residual at
    // least fourfold and moves no grain further than a pseudo-transient step may (a grain that
    // was a rattler there has no stiffness but the regularization in that factorization); else
    // the trial starts again from its predicted start.
    auto reused = [&]() {
        const double max_move = opts.ptc_max_move * (n_ ? r_.mean() : 1.0);
        for (int k = 0; k < opts.reuse_iter; ++k) {
            if (rf < opts.tol && rs < opts.tol) return true;
            const double before = std::sqrt(merit + rs * rs);
            VecX d_u(ndof);
            Vec3 d_e;
            newton_step(stress_mask, d_u, d_e);
            const double move = largest_move(d_u);
            if (move > max_move) break;
            du_ += d_u;
            e_ += d_e;
            evaluate(true);
            measure();
            ++rep.reused_iterations;
            rep.history.push_back(rf);
            if (!(std::sqrt(merit + rs * rs) <= 0.25 * before)) break;
        }
        if (rf < opts.tol && rs < opts.tol) return true;
        du_ = du_start;
        e_ = de;
        evaluate(true);
        measure();
        return false;
    };

    // The condensed tangent at the converged state, K^-1 B by iterative refinement on the last
    // factorization (Newton's last iterations, or the last converged trial of the step: a
    // state near this one) instead of a factorization of its own; false (nothing changed) if
    // the refinement does not reach the round-off of a direct solve within a few iterations,
    // each cutting the residual at least fourfold.
    auto tangent_by_refinement = [&]() {
        if (!factorized) return false;
        assemble(0.0);
        assembled = true;  // for the factorization that replaces a failed refinement
        MatX X = lu.solve(B_);
        const double scale = B_.cwiseAbs().maxCoeff();
        double before = std::numeric_limits<double>::infinity();
        for (int it = 0; it <= 4; ++it) {
            const MatX R = B_ - K * X;
            const double r = R.cwiseAbs().maxCoeff();
            if (r <= 1e-14 * scale) {
                kinv_b = X;
                tangent_ = Ce_ - Cs_ * X;
                rep.refined_tangent = true;
                return true;
            }
            if (!(r <= 0.25 * before)) return false;
            before = r;
            X += lu.solve(R);
        }
        return false;
    };

    // The fast path (Newton from the predicted start, skipped where the last step's first solve
    // had to relax: the relaxation restarts from that start, so a failed Newton attempt costs
    // factorizations and changes nothing).
    const bool skip_newton = !repeated && opts.relax_first && relax_first_ && opts.relax_steps > 0;
    // A repeated trial whose predecessor settled only on the dissipative path starts there
    // (opts.path_first): a nearby increment from a nearby start collapses alike.
    const bool path_start = repeated && opts.path_first && trial_dissipative_ && opts.path_steps > 0;
    bool ok = (reuse && reused()) ||
              (!skip_newton && !path_start && newton(std::min(opts.max_iter, opts.newton_iter)));
    if (!ok) {
        // The relaxation and the continuation start again from Newton's starting point (the
        // predicted fluctuation, or the committed state): the damped path from there, not
        // Newton's last jump, decides which equilibrium the cell settles in. Newton finishes from
        // where the relaxation ends; the continuation goes on from there if it fails.
        auto restart = [&](const VecX& u0) {
            du_ = u0;
            e_ = de;
            path_ref_ = false;
            evaluate(true);
            measure();
        };
        // A relaxation from Newton's start, then Newton (up to `limit` iterations in all) from
        // where it ended.
        auto relax_then_newton = [&](int steps, double goal, bool path, int limit) {
            restart(du_start);
            relax(stress_mask, steps, goal, path);
            evaluate(true);
            measure();
            if (!rep.needs_refresh) ok = newton(limit);
        };
        // No equilibrium that a single return mapping from the committed state reaches (a
        // collapse: the forces of that mapping do no dissipative work along a path, and the
        // relaxation and the continuation wander). The dissipative relaxation from Newton's
        // start settles, like DEM, to the tolerance itself (where the start is already near
        // equilibrium, Newton's trouble is there), and Newton and the continuation finish
        // from where it stops.
        bool path_tried = false;
        auto dissipative = [&]() {
            if (ok || rep.needs_refresh || opts.path_steps <= 0 || path_tried) return;
            path_tried = true;
            const int before = rep.relaxation_steps;
            relax_then_newton(opts.path_steps, opts.tol, true, rep.iterations + opts.newton_iter);
            rep.dissipative_steps += rep.relaxation_steps - before;
            if (!ok && !rep.needs_refresh) ok = ptc(stress_mask, rep.iterations + opts.max_iter);
        };
        if (path_start) dissipative();
        if (!ok && !rep.needs_refresh) {
            if (opts.relax_steps > 0)
                relax_then_newton(opts.relax_steps, opts.relax_tol, false,
                                  std::min(opts.max_iter, rep.iterations + opts.newton_iter));
            else
                restart(du_start);
            if (!ok && !rep.needs_refresh)
                ok = ptc(stress_mask, path_tried ? rep.iterations + opts.max_iter : opts.max_iter);
        }
        // A predicted start can lie on the far side of an instability: once more from the
        // committed state, with a budget of its own (before the dissipative relaxation, or
        // only where that fails too: opts.restart_first).
        auto from_committed = [&]() {
            if (ok || rep.needs_refresh || !du_start.any()) return;
            restart(VecX::Zero(ndof));
            ok = ptc(stress_mask, rep.iterations + opts.max_iter);
        };
        if (opts.restart_first) from_committed();
        dissipative();
        if (!opts.restart_first) from_committed();
    }

    if (ok) {
        // Grains held by fewer than two contacts carry no force at equilibrium and their
        // rotation is undetermined (only the regularization fixes it, so iterations can spin
        // them arbitrarily): their rotation increment is reset to zero unless that unbalances
        // the cell.
        // (loaded_contacts_ counts them at the converged state: every path above ends in evaluate.)
        const std::vector<int> held = loaded_contacts_;
        std::vector<int> sticking;
        const VecX du_converged = du_;
        bool pinned = false;
        for (int a = 0; a < n_; ++a)
            if (held[a] < 2 && du_[3 * a + 2] != 0.0) {
                du_[3 * a + 2] = 0.0;
                pinned = true;
            }
        if (pinned) {
            evaluate(true);
            measure();
            if (!(rf < opts.tol && rs < opts.tol)) {
                du_ = du_converged;
                evaluate(true);
                measure();
            }
        }
        if (!tangent_by_refinement()) {
            if (!factorize(0.0))
                throw std::runtime_error("singular cell stiffness at the converged state");
            VecX tmp_u(ndof);
            Vec3 tmp_e;
            tangent_ = newton_step(no_mask, tmp_u, tmp_e);
        }
        sf.converged = true;
        // The fluctuations of those grains are not predicted either, nor the rotations of grains
        // whose contacts all slide (no rotational stiffness: K^-1 B spins them without bound;
        // their first iteration finds the rotation, see free_rotation_steps).
        trial_predictor_ = -kinv_b;
        per_grain([](int status) { return status == Stick; }, sticking);
        for (int a = 0; a < n_; ++a) {
            if (held[a] < 2) trial_predictor_.middleRows(3 * a, 3).setZero();
            else if (sticking[a] == 0) trial_predictor_.row(3 * a + 2).setZero();
        }
        compute_closing_bound();
        rep.converged = true;
        rep.needs_refresh = closing_bound_ >= margin_;
    } else if (rep.message.empty()) {
        rep.message = "no equilibrium within " + std::to_string(rep.iterations - rep.damped_iterations) +
                      " Newton and " + std::to_string(rep.damped_iterations) +
                      " pseudo-transient iterations";
    }
    if (ok && closing_bound_ > opts.max_closing) {
        // Its contacts are not all known: candidates that cover them would be too many.
        ok = false;
        rep.converged = false;
        rep.message = "grains moved beyond the largest candidate margin";
    }
    rep.residual = rf;
    rep.stress_residual = rs;
    if (!repeated) first_relaxed_ = rep.relaxation_steps >= kRelaxedSteps;
    trial_dissipative_ = ok && rep.dissipative_steps > 0;
    trial_valid_ = ok;
    return rep;
}

void Cell::set_predictor(const MatX& p) {
    if (p.size() != 0 && (p.rows() != 3 * n_ || p.cols() != 3))
        throw std::invalid_argument("the predictor must be (3N, 3) or empty");
    predictor_ = p;
}

void Cell::commit() {
    if (!trial_valid_) throw std::runtime_error("commit() needs a converged solve()");
    const Mat2 F = Mat2::Identity() + strain_matrix(e_);
    for (int a = 0; a < n_; ++a) {
        const Vec2 u = du_.segment<2>(3 * a);
        x_.row(a) = (F * x_.row(a).transpose() + u).transpose();
        w_since_.row(a) = (F * w_since_.row(a).transpose() + u).transpose();
        theta_[a] += du_[3 * a + 2] / r_[a];
    }
    H_ = F * H_;
    F_since_ = F * F_since_;
    for (std::size_t c = 0; c < pairs_.size(); ++c) {
        Pair& p = pairs_[c];
        p.fn = fn_[c];
        p.ft = ft_[c];
        p.active = status_[c] != Open;
        p.bonded = p.bonded && bonded_[c];
    }
    du_.setZero();
    e_.setZero();
    path_ref_ = false;
    predictor_ = trial_predictor_;
    relax_first_ = first_relaxed_;
    trial_valid_ = false;
    step_lu_.reset();
    near_.reset();
}

}  // namespace gem
