// Binding of gem::SparseLU, the cells' sparse LU: for its tests, and (block = false: KLU) for
// the FE² macro solves. No logic beyond conversion.
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>

#include <stdexcept>

#include "sparse_lu.hpp"

namespace py = pybind11;

void bind_lu(py::module_& m) {
    m.def(
        "sparse_lu_solve",
        [](const gem::SparseLU::Matrix& A, const Eigen::MatrixXd& B, bool block) {
            gem::SparseLU lu;
            if (!lu.factorize(A, block)) throw std::runtime_error("the matrix is numerically singular");
            return py::make_tuple(lu.solve(B), lu.by_block());
        },
        py::arg("A"), py::arg("B"), py::arg("block") = true,
        "Solves A X = B (A a scipy.sparse CSC matrix) by the sparse LU of the GEM cells; returns X "
        "and whether the block LU solved it (True) or KLU, where the block LU broke down or "
        "`block` is false.");
}
