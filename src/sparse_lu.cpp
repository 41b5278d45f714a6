// KLU wrapper: see sparse_lu.hpp.
#include "sparse_lu.hpp"

#include <klu.h>

#include <algorithm>
#include <stdexcept>

namespace gem {

struct SparseLU::State {
    klu_common c;
    klu_symbolic* symbolic = nullptr;
    klu_numeric* numeric = nullptr;
};

SparseLU::SparseLU() : klu_(new State) {
    klu_defaults(&klu_->c);
    klu_->c.btf = 0;  // a cell's stiffness is one strongly connected block
}

SparseLU::~SparseLU() {
    release();
    delete klu_;
}

void SparseLU::release() {
    if (klu_->numeric) klu_free_numeric(&klu_->numeric, &klu_->c);
    if (klu_->symbolic) klu_free_symbolic(&klu_->symbolic, &klu_->c);
    klu_->numeric = nullptr;
    klu_->symbolic = nullptr;
}

bool SparseLU::full_factor(const Matrix& A) {
    int* Ap = const_cast<int*>(A.outerIndexPtr());
    int* Ai = const_cast<int*>(A.innerIndexPtr());
    double* Ax = const_cast<double*>(A.valuePtr());
    if (klu_->numeric) klu_free_numeric(&klu_->numeric, &klu_->c);
    klu_->numeric = klu_factor(Ap, Ai, Ax, klu_->symbolic, &klu_->c);
    if (!klu_->numeric || klu_->c.status != KLU_OK) return false;
    klu_rcond(klu_->symbolic, klu_->numeric, &klu_->c);
    rcond_fresh_ = klu_->c.rcond;
    return rcond_fresh_ > 0.0;
}

bool SparseLU::factorize(const Matrix& A, bool block) {
    ok_ = false;
    by_block_ = block && block_.factorize(A);
    ok_ = by_block_ || klu_factorize(A);
    return ok_;
}

bool SparseLU::klu_factorize(const Matrix& A) {
    if (A.rows() != A.cols() || !A.isCompressed())
        throw std::invalid_argument("SparseLU needs a compressed square matrix");
    int* Ap = const_cast<int*>(A.outerIndexPtr());
    int* Ai = const_cast<int*>(A.innerIndexPtr());
    double* Ax = const_cast<double*>(A.valuePtr());
    if (!(klu_->symbolic && same_pattern(A, outer_, inner_))) {
        release();
        n_ = static_cast<int>(A.rows());
        outer_.assign(Ap, Ap + n_ + 1);
        inner_.assign(Ai, Ai + A.nonZeros());
        klu_->symbolic = klu_analyze(n_, Ap, Ai, &klu_->c);
        if (!klu_->symbolic) throw std::runtime_error("KLU could not analyze the cell stiffness");
        return full_factor(A);
    }
    if (!klu_->numeric) return full_factor(A);
    if (!klu_refactor(Ap, Ai, Ax, klu_->symbolic, klu_->numeric, &klu_->c) || klu_->c.status != KLU_OK)
        return full_factor(A);
    klu_rcond(klu_->symbolic, klu_->numeric, &klu_->c);
    // The old pivot order may have gone bad for the new values: start afresh.
    if (!(klu_->c.rcond > 1e-3 * rcond_fresh_)) return full_factor(A);
    return true;
}

Eigen::MatrixXd SparseLU::solve(const Eigen::MatrixXd& B) const {
    if (!ok_) throw std::logic_error("SparseLU::solve before a successful factorize");
    if (by_block_) return block_.solve(B);
    Eigen::MatrixXd X = B;
    if (X.cols() > 0)
        klu_solve(klu_->symbolic, klu_->numeric, n_, static_cast<int>(X.cols()), X.data(), &klu_->c);
    return X;
}

}  // namespace gem
