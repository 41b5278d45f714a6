"""Build of the compiled GEM core; all metadata lives in setup.cfg."""
from glob import glob

from pybind11.setup_helpers import Pybind11Extension
from setuptools import setup

core = Pybind11Extension(
    "yade_fe2._core",
    sorted(glob("src/*.cpp")),
    depends=sorted(glob("src/*.hpp")),
    include_dirs=["src", "/usr/include/eigen3", "/usr/include/suitesparse"],
    libraries=["klu", "amd", "colamd", "btf", "suitesparseconfig"],
    cxx_std=17,
    extra_compile_args=["-O3", "-DNDEBUG", "-fno-math-errno"],
)

setup(ext_modules=[core])
