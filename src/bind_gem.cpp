// Bindings of gem::Cell: arrays in and out as NumPy, no logic beyond conversion.
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "gem_cell.hpp"

namespace py = pybind11;

namespace {

using IntArray = Eigen::Matrix<std::int64_t, Eigen::Dynamic, 1>;
using IntMat = Eigen::Matrix<std::int64_t, Eigen::Dynamic, Eigen::Dynamic>;

void set_pairs(gem::Cell& cell, const IntArray& i, const IntArray& j, const IntMat& shift,
               const gem::VecX& fn, const gem::VecX& ft, const std::vector<bool>& bonded,
               const std::vector<bool>& active) {
    const auto m = i.size();
    if (j.size() != m || shift.rows() != m || shift.cols() != 2 || fn.size() != m ||
        ft.size() != m || static_cast<long>(bonded.size()) != m ||
        static_cast<long>(active.size()) != m)
        throw std::invalid_argument("pair arrays must all have one row per pair (shift: (M, 2))");
    std::vector<gem::Pair> pairs(m);
    for (Eigen::Index c = 0; c < m; ++c)
        pairs[c] = {static_cast<int>(i[c]), static_cast<int>(j[c]), static_cast<int>(shift(c, 0)),
                    static_cast<int>(shift(c, 1)), fn[c], ft[c], bonded[c], active[c]};
    cell.set_pairs(pairs);
}

py::dict pairs(const gem::Cell& cell) {
    const auto& p = cell.pairs();
    const auto m = static_cast<Eigen::Index>(p.size());
    IntArray i(m), j(m);
    IntMat shift(m, 2);
    gem::VecX fn(m), ft(m);
    std::vector<bool> bonded(m), active(m);
    for (Eigen::Index c = 0; c < m; ++c) {
        i[c] = p[c].i;
        j[c] = p[c].j;
        shift(c, 0) = p[c].sx;
        shift(c, 1) = p[c].sy;
        fn[c] = p[c].fn;
        ft[c] = p[c].ft;
        bonded[c] = p[c].bonded;
        active[c] = p[c].active;
    }
    py::dict d;
    d["i"] = i;
    d["j"] = j;
    d["shift"] = shift;
    d["fn"] = fn;
    d["ft"] = ft;
    d["bonded"] = bonded;
    d["active"] = active;
    return d;
}

}  // namespace

void bind_gem(py::module_& m) {
    py::class_<gem::ContactLaw>(m, "ContactLaw")
        .def(py::init<double, double, double, double>(), py::arg("kn"), py::arg("kt"),
             py::arg("tan_phi"), py::arg("cohesion"))
        .def_readonly("kn", &gem::ContactLaw::kn)
        .def_readonly("kt", &gem::ContactLaw::kt)
        .def_readonly("tan_phi", &gem::ContactLaw::tan_phi)
        .def_readonly("cohesion", &gem::ContactLaw::cohesion);

    py::class_<gem::SolveOptions>(m, "SolveOptions")
        .def(py::init<>())
        .def_readwrite("tol", &gem::SolveOptions::tol)
        .def_readwrite("max_iter", &gem::SolveOptions::max_iter)
        .def_readwrite("regularization", &gem::SolveOptions::regularization)
        .def_readwrite("max_strain_iter", &gem::SolveOptions::max_strain_iter)
        .def_readwrite("newton_iter", &gem::SolveOptions::newton_iter)
        .def_readwrite("ptc_tau0", &gem::SolveOptions::ptc_tau0)
        .def_readwrite("ptc_mass", &gem::SolveOptions::ptc_mass)
        .def_readwrite("ptc_reject", &gem::SolveOptions::ptc_reject)
        .def_readwrite("ptc_max_move", &gem::SolveOptions::ptc_max_move)
        .def_readwrite("newton_max_move", &gem::SolveOptions::newton_max_move)
        .def_readwrite("max_closing", &gem::SolveOptions::max_closing)
        .def_readwrite("ptc_stall", &gem::SolveOptions::ptc_stall)
        .def_readwrite("relax_steps", &gem::SolveOptions::relax_steps)
        .def_readwrite("relax_tol", &gem::SolveOptions::relax_tol)
        .def_readwrite("path_steps", &gem::SolveOptions::path_steps)
        .def_readwrite("predictor", &gem::SolveOptions::predictor)
        .def_readwrite("reuse_iter", &gem::SolveOptions::reuse_iter)
        .def_readwrite("relax_first", &gem::SolveOptions::relax_first)
        .def_readwrite("restart_first", &gem::SolveOptions::restart_first)
        .def_readwrite("path_first", &gem::SolveOptions::path_first);

    py::class_<gem::SolveReport>(m, "SolveReport")
        .def_readonly("converged", &gem::SolveReport::converged)
        .def_readonly("needs_refresh", &gem::SolveReport::needs_refresh)
        .def_readonly("iterations", &gem::SolveReport::iterations)
        .def_readonly("reused_iterations", &gem::SolveReport::reused_iterations)
        .def_readonly("damped_iterations", &gem::SolveReport::damped_iterations)
        .def_readonly("relaxation_steps", &gem::SolveReport::relaxation_steps)
        .def_readonly("dissipative_steps", &gem::SolveReport::dissipative_steps)
        .def_readonly("factorizations", &gem::SolveReport::factorizations)
        .def_readonly("refined_tangent", &gem::SolveReport::refined_tangent)
        .def_readonly("residual", &gem::SolveReport::residual)
        .def_readonly("stress_residual", &gem::SolveReport::stress_residual)
        .def_readonly("message", &gem::SolveReport::message)
        .def_readonly("history", &gem::SolveReport::history);

    py::class_<gem::Cell>(m, "GemCell")
        .def(py::init<const gem::Mat2&, const gem::MatX&, const gem::VecX&, const gem::VecX&,
                      const gem::ContactLaw&, double>(),
             py::arg("hsize"), py::arg("centres"), py::arg("radii"), py::arg("rotations"),
             py::arg("law"), py::arg("thickness"))
        .def("copy", [](const gem::Cell& c) { return gem::Cell(c); })
        .def("set_pairs", &set_pairs, py::arg("i"), py::arg("j"), py::arg("shift"), py::arg("fn"),
             py::arg("ft"), py::arg("bonded"), py::arg("active"))
        .def("pairs", &pairs)
        .def("set_margin", &gem::Cell::set_margin, py::arg("margin"))
        .def_property_readonly("margin", &gem::Cell::margin)
        .def_property_readonly("motion_gradient", &gem::Cell::motion_gradient)
        .def_property_readonly("motion_fluctuation", &gem::Cell::motion_fluctuation)
        .def("set_motion", &gem::Cell::set_motion, py::arg("gradient"), py::arg("fluctuation"))
        .def("solve", &gem::Cell::solve, py::arg("de"), py::arg("stress_mask"), py::arg("target"),
             py::arg("options"), py::call_guard<py::gil_scoped_release>())
        .def("commit", &gem::Cell::commit)
        .def_property_readonly("stress", &gem::Cell::stress)
        .def_property_readonly("strain_increment", &gem::Cell::strain_increment)
        .def_property_readonly("tangent", &gem::Cell::tangent)
        .def_property_readonly("fluctuation", &gem::Cell::fluctuation)
        .def_property_readonly("status", &gem::Cell::status)
        .def_property_readonly("trial_fn", &gem::Cell::trial_fn)
        .def_property_readonly("trial_ft", &gem::Cell::trial_ft)
        .def_property_readonly("trial_bonded", &gem::Cell::trial_bonded)
        .def_property_readonly("unbalanced", &gem::Cell::unbalanced)
        .def_property("predictor", &gem::Cell::predictor, &gem::Cell::set_predictor)
        .def_property("relax_first", &gem::Cell::relax_first, &gem::Cell::set_relax_first)
        .def_property_readonly("closing_bound", &gem::Cell::closing_bound)
        .def_property_readonly("hsize", &gem::Cell::hsize)
        .def_property_readonly("centres", &gem::Cell::centres)
        .def_property_readonly("radii", &gem::Cell::radii)
        .def_property_readonly("rotations", &gem::Cell::rotations)
        .def_property_readonly("thickness", &gem::Cell::thickness);
}
