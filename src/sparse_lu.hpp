// Sparse LU of the cell stiffness: by BlockLU (its 3 x 3 blocks, no pivoting between them),
// and where that breaks down, by SuiteSparse KLU (partial pivoting), which keeps its symbolic
// analysis and pivot sequence while the sparsity pattern does not change. A KLU
// refactorization whose pivots degrade (KLU's condition estimate below 1e-3 of that of the last
// fresh factorization) is redone from scratch, so results never rest on a stale pivoting. For a
// 400-grain cell's stick stiffness (1200 unknowns), BlockLU factorizes in 1.0 ms and solves in
// 0.035 ms, KLU in 4.7 and 0.089 ms, to the same residual (measured once in development).
#pragma once

#include <Eigen/Dense>
#include <Eigen/Sparse>
#include <vector>

#include "block_lu.hpp"

namespace gem {

class SparseLU {
public:
    using Matrix = Eigen::SparseMatrix<double, Eigen::ColMajor, int>;
    SparseLU();
    ~SparseLU();
    SparseLU(const SparseLU&) = delete;
    SparseLU& operator=(const SparseLU&) = delete;

    // Factorizes a compressed square matrix; false if it is numerically singular. With
    // `block` false, by KLU alone (partial pivoting: a matrix that is not a cell's stiffness).
    bool factorize(const Matrix& A, bool block = true);
    // Solves A X = B for the last factorized A (every column of B).
    Eigen::MatrixXd solve(const Eigen::MatrixXd& B) const;
    // Whether the last factorization is BlockLU's (else KLU's).
    bool by_block() const { return by_block_; }

private:
    bool klu_factorize(const Matrix& A);  // KLU, keeping its analysis while the pattern holds
    bool full_factor(const Matrix& A);
    void release();

    BlockLU block_;
    bool by_block_ = false;  // the last factorization is block_'s
    struct State;  // KLU's common block and its symbolic and numeric objects
    State* klu_;
    std::vector<int> outer_, inner_;
    double rcond_fresh_ = 0.0;
    int n_ = 0;
    bool ok_ = false;
};

}  // namespace gem
