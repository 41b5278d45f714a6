// The single pybind11 module yade_fe2._core: thin bindings over the C++ kernels.
#include <pybind11/pybind11.h>

namespace py = pybind11;

void bind_gem(py::module_& m);
void bind_lu(py::module_& m);

PYBIND11_MODULE(_core, m) {
    m.doc() = "Compiled core of yade-fe2: the quasi-static GEM periodic-cell solver.";
    bind_gem(m);
    bind_lu(m);
}
