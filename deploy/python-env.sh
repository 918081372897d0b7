#!/usr/bin/env bash
# Creates (once) the Python virtual environment of the interoperability tools and tests: a zenoh
# client of the same zenoh version as the Rust workspace (eclipse-zenoh 1.10.2), a generic CBOR
# codec (cbor2), an MCAP reader this project did not write (mcap, Foxglove's), and for the Foxglove
# live view's protocol client and snapshot tool (tests/python/foxglove_client.py,
# foxglove_snapshot.py) a WebSocket client (websockets), protobuf and Pillow. Prints the
# interpreter's path. deploy/setup.sh runs it; the tests that need it call it too (it is fast
# once the environment exists).
#
#   deploy/python-env.sh          # prints e.g. /root/.cache/lfd/interop-venv/bin/python
#
# LFD_INTEROP_VENV overrides the directory (default ${LFD_CACHE_DIR:-$HOME/.cache/lfd}/interop-venv).
set -euo pipefail
VENV=${LFD_INTEROP_VENV:-${LFD_CACHE_DIR:-$HOME/.cache/lfd}/interop-venv}
PKGS=(eclipse-zenoh==1.10.2 cbor2==6.3.0 mcap==1.6.0 websockets==17.4 protobuf==7.37.1 Pillow==13.0.0)
check='import importlib.metadata as m, zenoh, cbor2, mcap, websockets, google.protobuf, PIL
for n, want in (("eclipse-zenoh", "1.10.2"), ("websockets", "17.4"), ("protobuf", "7.37.1"), ("Pillow", "13.0.0")):
    v = m.version(n); assert v == want, (n, v)'
if [[ ! -x $VENV/bin/python ]] || ! "$VENV/bin/python" -c "$check" 2>/dev/null; then
    echo "python-env: creating $VENV with ${PKGS[*]}" >&2
    python3 -m venv "$VENV" >&2 || { echo "python-env: python3 -m venv failed: apt-get install python3-venv" >&2; exit 1; }
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "${PKGS[@]}" >&2 \
        || { echo "python-env: pip could not install ${PKGS[*]} (is the package index reachable?)" >&2; exit 1; }
    "$VENV/bin/python" -c "$check" >&2 || { echo "python-env: $VENV does not import zenoh, cbor2, mcap, websockets, protobuf and PIL at the pinned versions" >&2; exit 1; }
fi
echo "$VENV/bin/python"
