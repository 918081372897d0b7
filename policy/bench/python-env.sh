#!/usr/bin/env bash
# Creates (once) the Python virtual environment used by the reference scripts: the scikit-learn
# fixture generator and the benchmarks' NumPy/scikit-learn side. Prints the interpreter's path.
# Tests never need it: they read the committed JSON fixtures.
set -euo pipefail
VENV=${LFD_PY_VENV:-${LFD_CACHE_DIR:-$HOME/.cache/lfd}/pyref-venv}
PKGS=(numpy==2.4.6 scipy==1.17.1 scikit-learn==1.9.1 threadpoolctl)
if [[ ! -x $VENV/bin/python ]] || ! "$VENV/bin/python" -c 'import numpy, scipy, sklearn' 2>/dev/null; then
    echo "python-env: creating $VENV with ${PKGS[*]}" >&2
    python3 -m venv "$VENV" >&2 || { echo "python-env: python3 -m venv failed: apt-get install python3-venv" >&2; exit 1; }
    "$VENV/bin/python" -m pip install --quiet --upgrade pip >&2
    "$VENV/bin/python" -m pip install --quiet "${PKGS[@]}" >&2
fi
echo "$VENV/bin/python"
