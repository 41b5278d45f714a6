// The single pybind11 module yade_fe2._core: thin bindings over the C++ kernels.
#include <pybind11/pybind11.h>

namespace py = pybind11;

PYBIND11_MODULE(_core, m) {
    m.doc() = "Compiled core of yade-fe2 (GEM periodic-cell solver).";
    m.attr("abi_version") = 1;
}
