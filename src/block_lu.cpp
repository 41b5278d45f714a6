// Block LU without pivoting between blocks: see block_lu.hpp.
#include "block_lu.hpp"

#include <amd.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace gem {

namespace {
using Map3 = Eigen::Map<Eigen::Matrix3d>;
using Map3c = Eigen::Map<const Eigen::Matrix3d>;
}  // namespace

bool same_pattern(const Eigen::SparseMatrix<double, Eigen::ColMajor, int>& A, const std::vector<int>& outer,
                  const std::vector<int>& inner) {
    const auto n = static_cast<std::size_t>(A.outerSize());
    const auto nnz = static_cast<std::size_t>(A.nonZeros());
    return outer.size() == n + 1 && inner.size() == nnz &&
           std::equal(A.outerIndexPtr(), A.outerIndexPtr() + n + 1, outer.begin()) &&
           std::equal(A.innerIndexPtr(), A.innerIndexPtr() + nnz, inner.begin());
}

bool BlockLU::analyze(const Matrix& A) {
    nb_ = 0;
    const int n = static_cast<int>(A.rows());
    if (n != A.cols() || n % 3 != 0 || n == 0) return false;
    const int nb = n / 3;
    const int* Ap = A.outerIndexPtr();
    const int* Ai = A.innerIndexPtr();
    // The block graph (symmetrized, without its diagonal), in compressed columns for AMD.
    std::vector<std::vector<int>> adj(nb);
    for (int c = 0; c < n; ++c)
        for (int e = Ap[c]; e < Ap[c + 1]; ++e) {
            const int I = Ai[e] / 3, J = c / 3;
            if (I != J) adj[I].push_back(J), adj[J].push_back(I);
        }
    std::vector<int> Bp(nb + 1, 0), Bi;
    for (int J = 0; J < nb; ++J) {
        std::sort(adj[J].begin(), adj[J].end());
        adj[J].erase(std::unique(adj[J].begin(), adj[J].end()), adj[J].end());
        Bi.insert(Bi.end(), adj[J].begin(), adj[J].end());
        Bp[J + 1] = static_cast<int>(Bi.size());
    }
    perm_.assign(nb, 0);
    int none = 0;  // AMD wants a row index array even for a block-diagonal pattern
    if (amd_order(nb, Bp.data(), Bi.empty() ? &none : Bi.data(), perm_.data(), nullptr, nullptr) < AMD_OK)
        return false;
    std::vector<int> iperm(nb);
    for (int k = 0; k < nb; ++k) iperm[perm_[k]] = k;
    // Symbolic elimination: the pattern of column k of L is its own below k and that of its
    // children in the elimination tree, without k.
    std::vector<std::vector<int>> children(nb);
    std::vector<int> mark(nb, -1), column;
    start_.assign(1, 0);
    rows_.clear();
    for (int k = 0; k < nb; ++k) {
        column.clear();
        mark[k] = k;
        for (const int J : adj[perm_[k]]) {
            const int i = iperm[J];
            if (i > k && mark[i] != k) mark[i] = k, column.push_back(i);
        }
        for (const int c : children[k])
            for (int q = start_[c]; q < start_[c + 1]; ++q) {
                const int i = rows_[q];
                if (mark[i] != k) mark[i] = k, column.push_back(i);
            }
        std::sort(column.begin(), column.end());
        if (!column.empty()) children[column.front()].push_back(k);
        rows_.insert(rows_.end(), column.begin(), column.end());
        start_.push_back(static_cast<int>(rows_.size()));
    }
    const int nnzb = static_cast<int>(rows_.size());
    // Where every entry of A goes.
    auto position = [&](int k, int i) {
        const auto first = rows_.begin() + start_[k], last = rows_.begin() + start_[k + 1];
        return static_cast<int>(std::lower_bound(first, last, i) - rows_.begin());
    };
    scatter_.resize(A.nonZeros());
    for (int c = 0; c < n; ++c)
        for (int e = Ap[c]; e < Ap[c + 1]; ++e) {
            const int r = Ai[e];
            const int i = iperm[r / 3], j = iperm[c / 3], a = r % 3, b = c % 3;
            int block;
            if (i == j) block = i;
            else if (i > j) block = nb + position(j, i);         // L(i, j)
            else block = nb + nnzb + position(i, j);             // U(i, j)
            scatter_[e] = 9 * block + a + 3 * b;
        }
    values_.assign(9 * (nb + 2 * static_cast<std::size_t>(nnzb)), 0.0);
    dinv_.resize(nb);
    outer_.assign(Ap, Ap + n + 1);
    inner_.assign(Ai, Ai + A.nonZeros());
    nb_ = nb;
    return true;
}

bool BlockLU::factorize(const Matrix& A) {
    ok_ = false;
    if (!A.isCompressed()) throw std::invalid_argument("BlockLU needs a compressed matrix");
    if (!(nb_ > 0 && same_pattern(A, outer_, inner_)) && !analyze(A)) return false;
    const int nb = nb_, nnzb = static_cast<int>(rows_.size());
    std::fill(values_.begin(), values_.end(), 0.0);
    const double* Ax = A.valuePtr();
    double amax = 0.0;
    for (std::size_t e = 0; e < scatter_.size(); ++e) {
        values_[scatter_[e]] += Ax[e];
        amax = std::max(amax, std::abs(Ax[e]));
    }
    double* D = values_.data();
    double* L = D + 9 * static_cast<std::size_t>(nb);
    double* U = L + 9 * static_cast<std::size_t>(nnzb);
    // Left-looking: column j of L and row j of U take the updates of every earlier k with
    // L(j, k) != 0, found through lists of the columns whose next row below is j.
    std::vector<int> head(nb, -1), next(nb, -1), ptr(nb, 0), where(nb, -1);
    double umax = 0.0;
    for (int j = 0; j < nb; ++j) {
        for (int q = start_[j]; q < start_[j + 1]; ++q) where[rows_[q]] = q;
        Map3 Djj(D + 9 * j);
        for (int k = head[j], nk; k != -1; k = nk) {
            nk = next[k];
            const int p = ptr[k];
            const Eigen::Matrix3d Ljk = Map3c(L + 9 * p), Ukj = Map3c(U + 9 * p);
            Djj.noalias() -= Ljk * Ukj;
            for (int q = p + 1; q < start_[k + 1]; ++q) {
                const int w = where[rows_[q]];
                Map3(L + 9 * w).noalias() -= Map3c(L + 9 * q) * Ukj;
                Map3(U + 9 * w).noalias() -= Ljk * Map3c(U + 9 * q);
            }
            ptr[k] = p + 1;
            if (p + 1 < start_[k + 1]) {
                const int i = rows_[p + 1];
                next[k] = head[i];
                head[i] = k;
            }
        }
        const Eigen::FullPivLU<Eigen::Matrix3d> dlu(Djj);
        if (!Djj.allFinite() || !dlu.isInvertible()) return false;
        dinv_[j] = dlu.inverse();
        umax = std::max(umax, Djj.cwiseAbs().maxCoeff());
        for (int q = start_[j]; q < start_[j + 1]; ++q) {
            Map3 Lij(L + 9 * q);
            Lij = (Lij * dinv_[j]).eval();
            umax = std::max(umax, Map3c(U + 9 * q).cwiseAbs().maxCoeff());
            where[rows_[q]] = -1;
        }
        ptr[j] = start_[j];
        if (start_[j] < start_[j + 1]) {
            const int i = rows_[start_[j]];
            next[j] = head[i];
            head[i] = j;
        }
    }
    ok_ = std::isfinite(umax) && umax <= kMaxGrowth * amax;
    return ok_;
}

Eigen::MatrixXd BlockLU::solve(const Eigen::MatrixXd& B) const {
    if (!ok_) throw std::logic_error("BlockLU::solve before a successful factorize");
    const int nb = nb_, nnzb = static_cast<int>(rows_.size());
    const double* L = values_.data() + 9 * static_cast<std::size_t>(nb);
    const double* U = L + 9 * static_cast<std::size_t>(nnzb);
    Eigen::MatrixXd X(B.rows(), B.cols());
    Eigen::Matrix<double, 3, Eigen::Dynamic> y(3, nb);
    for (int c = 0; c < B.cols(); ++c) {
        for (int k = 0; k < nb; ++k) y.col(k) = B.col(c).segment<3>(3 * perm_[k]);
        for (int k = 0; k < nb; ++k) {
            const Eigen::Vector3d yk = y.col(k);
            for (int q = start_[k]; q < start_[k + 1]; ++q) y.col(rows_[q]).noalias() -= Map3c(L + 9 * q) * yk;
        }
        for (int k = nb - 1; k >= 0; --k) {
            Eigen::Vector3d t = y.col(k);
            for (int q = start_[k]; q < start_[k + 1]; ++q) t.noalias() -= Map3c(U + 9 * q) * y.col(rows_[q]);
            y.col(k) = dinv_[k] * t;
        }
        for (int k = 0; k < nb; ++k) X.col(c).segment<3>(3 * perm_[k]) = y.col(k);
    }
    return X;
}

}  // namespace gem
