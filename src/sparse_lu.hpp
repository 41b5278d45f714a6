// Sparse LU of the cell stiffness by SuiteSparse KLU, keeping the symbolic analysis and the pivot
// sequence while the sparsity pattern does not change (the solves of one step): a numeric
// refactorization then costs about 60 % of a fresh factorization (1.5 against 2.6 ms for 400
// grains). A refactorization whose pivots degrade (KLU's condition estimate below 1e-3 of that
// of the last fresh factorization) is redone from scratch, so results never rest on a stale
// pivoting.
#pragma once

#include <Eigen/Dense>
#include <Eigen/Sparse>
#include <vector>

namespace gem {

class SparseLU {
public:
    using Matrix = Eigen::SparseMatrix<double, Eigen::ColMajor, int>;
    SparseLU();
    ~SparseLU();
    SparseLU(const SparseLU&) = delete;
    SparseLU& operator=(const SparseLU&) = delete;

    // Factorizes a compressed square matrix; false if it is numerically singular.
    bool factorize(const Matrix& A);
    // Solves A X = B for the last factorized A (every column of B).
    Eigen::MatrixXd solve(const Eigen::MatrixXd& B) const;

private:
    bool same_pattern(const Matrix& A) const;
    bool full_factor(const Matrix& A);
    void release();

    struct State;  // KLU's common block and its symbolic and numeric objects
    State* klu_;
    std::vector<int> outer_, inner_;
    double rcond_fresh_ = 0.0;
    int n_ = 0;
};

}  // namespace gem
