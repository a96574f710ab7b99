#!/usr/bin/env bash
# Install the Debian packages the Python dependencies need at build or run time:
#   libsuitesparse-dev  CHOLMOD headers and libraries for scikit-sparse==0.4.16
#   libgl1              libGL for pymeshlab
#   libopenblas0-pthread  an optimised BLAS/LAPACK for CHOLMOD's supernodal
#                       factorisations (Debian's default reference BLAS is
#                       about 13x slower on the registration's systems)
set -euo pipefail
need=()
for pkg in libsuitesparse-dev libgl1 libopenblas0-pthread; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
    echo "installing Debian packages: ${need[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
else
    echo "error: missing system packages: ${need[*]}" >&2
    echo "install them with:  sudo apt-get install ${need[*]}" >&2
    echo "then run make again." >&2
    exit 1
fi
