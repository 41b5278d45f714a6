#!/usr/bin/env bash
# Installs everything yade-fe2 needs on a fresh Debian 12 machine (run as root) and then
# installs yade-fe2 itself for Debian's /usr/bin/python3, so that `yade`, `yade-batch` and
# `/usr/bin/python3` all import it. Idempotent: a second run only rebuilds the package.
#
# Debian provides YADE, numpy, scipy, matplotlib, h5py, mpi4py, pybind11, Eigen and SuiteSparse (KLU); PyPI provides
# scikit-fem only, installed with --no-deps so that pip never replaces Debian's numpy or scipy.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=/usr/bin/python3
SKFEM_VERSION=12.0.2
DEBS=(yade python3-yade g++ make python3-dev python3-pip python3-setuptools python3-wheel
      python3-pybind11 pybind11-dev libeigen3-dev libsuitesparse-dev python3-numpy python3-scipy
      python3-matplotlib python3-h5py python3-mpi4py openmpi-bin python3-pytest python3-tqdm)

missing=()
for p in "${DEBS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "bootstrap: installing Debian packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q "${missing[@]}"
fi

PIP=("$PY" -m pip install --quiet --break-system-packages --no-deps --no-build-isolation
     --root-user-action=ignore --disable-pip-version-check)
if ! "$PY" -c "import skfem, sys; sys.exit(skfem.__version__ != '$SKFEM_VERSION')" 2>/dev/null; then
  echo "bootstrap: installing scikit-fem $SKFEM_VERSION from PyPI (no dependencies)"
  "${PIP[@]}" "scikit-fem==$SKFEM_VERSION"
fi

echo "bootstrap: building and installing yade-fe2"
"${PIP[@]}" --force-reinstall .
"$PY" -c "import yade_fe2, numpy, scipy; print('bootstrap: yade_fe2', yade_fe2.__version__, '| numpy', numpy.__version__, numpy.__file__)"
