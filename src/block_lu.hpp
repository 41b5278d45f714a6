// Sparse LU of a matrix made of 3 x 3 blocks with a symmetric block pattern (a cell's
// stiffness: one block row and column per grain), without pivoting between blocks: A = L U with
// L unit block lower triangular and U block upper triangular, in an AMD ordering of the block
// graph, by a left-looking elimination whose updates are fixed-size 3 x 3 products. The
// analysis (ordering, elimination tree, the block pattern of the factors and where every entry
// of A goes in them) is kept while the pattern of A does not change. No pivoting between blocks
// is safe where every diagonal block dominates what eliminations add to it, as in a stiffness
// whose contacts are mostly stuck; factorize() fails (and SparseLU falls back to KLU) where a
// diagonal block becomes singular or the factors grow beyond kMaxGrowth times A.
#pragma once

#include <Eigen/Dense>
#include <Eigen/Sparse>
#include <vector>

namespace gem {

// Whether A has the compressed-column pattern (outer, inner) recorded of an earlier matrix.
bool same_pattern(const Eigen::SparseMatrix<double, Eigen::ColMajor, int>& A, const std::vector<int>& outer,
                  const std::vector<int>& inner);

class BlockLU {
public:
    using Matrix = Eigen::SparseMatrix<double, Eigen::ColMajor, int>;
    // Largest entry of the factors over the largest of A that a factorization may reach.
    static constexpr double kMaxGrowth = 1e8;

    // Factorizes a compressed square matrix of 3 x 3 blocks; false if it is not one (n not a
    // multiple of 3), or if the factorization breaks down (see above).
    bool factorize(const Matrix& A);
    // Solves A X = B for the last factorized A (every column of B).
    Eigen::MatrixXd solve(const Eigen::MatrixXd& B) const;
    bool ready() const { return ok_; }

private:
    bool analyze(const Matrix& A);

    int nb_ = 0;                      // block rows
    std::vector<int> outer_, inner_;  // the analysed pattern of A
    std::vector<int> perm_;           // block k of the elimination is block perm_[k] of A
    // Block pattern of the factors: column k of L and row k of U hold the blocks (i, k) and
    // (k, i) for i in rows_[start_[k] .. start_[k + 1]), ascending, all > k.
    std::vector<int> start_, rows_;
    // Where entry e of A's values goes: an index into values_ (3 x 3 column-major blocks: the
    // diagonal blocks first, then L's and U's blocks in the order of rows_).
    std::vector<int> scatter_;
    std::vector<double> values_;
    std::vector<Eigen::Matrix3d> dinv_;  // inverses of the diagonal blocks of U
    bool ok_ = false;
};

}  // namespace gem
