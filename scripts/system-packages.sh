#!/usr/bin/env bash
# Install the Debian packages the Python dependencies need at build or run time:
#   libsuitesparse-dev  CHOLMOD headers and libraries for scikit-sparse==0.4.16
#   libgl1              libGL for pymeshlab
#   libopenblas0-pthread  an optimised BLAS/LAPACK for CHOLMOD's supernodal
#                       factorisations (Debian's default reference BLAS is
#                       about 13x slower on the registration's systems)
# and, when run as root, the optional ones the export and report checks use:
#   blender             imports the exported OBJ + PC2/MDD, USD and glb in tests
#   python3-numpy       NumPy for Blender's Python (its glTF importer needs it)
#   chromium            opens the report's viewer page headless in tests
#   nodejs, npm         run the Khronos glTF validator (only when `node`/`npm`
#                       are missing: a NodeSource nodejs already brings npm)
# Then the Node tools pinned in scripts/node/package-lock.json (gltf-validator,
# three.js for the viewer page) are installed into .tools/node_modules.
# Without the optional packages, the tests that need them are skipped and say why.
# Idempotent: installed packages and an up-to-date .tools are detected and skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
need=()
for pkg in libsuitesparse-dev libgl1 libopenblas0-pthread; do
    installed "$pkg" || need+=("$pkg")
done
optional=()
for pkg in blender python3-numpy chromium; do
    installed "$pkg" || optional+=("$pkg")
done
command -v node >/dev/null || optional+=(nodejs)
command -v npm >/dev/null || optional+=(npm)
if [ ${#need[@]} -gt 0 ] || [ ${#optional[@]} -gt 0 ]; then
    if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
        echo "installing Debian packages: ${need[*]} ${optional[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" "${optional[@]}" >/dev/null
    elif [ ${#need[@]} -gt 0 ]; then
        echo "error: missing system packages: ${need[*]}" >&2
        echo "install them with:  sudo apt-get install ${need[*]} ${optional[*]}" >&2
        echo "then run make again." >&2
        exit 1
    else
        echo "note: optional packages missing (the Blender, Chromium and glTF-validator tests will be skipped): ${optional[*]}" >&2
        echo "install them with:  sudo apt-get install ${optional[*]}" >&2
    fi
fi
# Node tools, pinned by the lock file
if command -v npm >/dev/null; then
    if ! cmp -s scripts/node/package-lock.json .tools/package-lock.json || [ ! -d .tools/node_modules/gltf-validator ] || [ ! -d .tools/node_modules/three ]; then
        echo "installing Node tools into .tools/node_modules"
        mkdir -p .tools
        cp scripts/node/package.json scripts/node/package-lock.json .tools/
        (cd .tools && npm ci --no-audit --no-fund --loglevel=error >/dev/null) ||
            echo "warning: npm ci in .tools failed; the glTF-validator and viewer tests will be skipped" >&2
    fi
else
    echo "note: npm not found; the glTF validator and the viewer's three.js are not installed" >&2
fi
