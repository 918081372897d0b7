#!/usr/bin/env bash
# One-command set-up for a fresh Debian 12 machine (also what CI runs).
#
#   deploy/setup.sh            # as root, or as a user with sudo
#
# It installs, idempotently:
#   1. Debian packages: OpenCV (dev), clang/libclang (for opencv-rust's binding generator),
#      the Mesa EGL runtime (headless offscreen rendering on the CPU), python3-pip, python3-venv,
#      pkg-config, iproute2 (the multi-host tests' network namespaces), openssl (the secure
#      profile's certificates, deploy/make-credentials.sh).
#   2. MuJoCo 3.17.0 (libmujoco.so, what mujoco-rs 7.0.0 wraps), unpacked from the official
#      Python wheel on the package index, sha256-pinned, with its licence files, into
#      /opt/mujoco-3.17.0, and registered with ldconfig so binaries find it at run time.
#      .cargo/config.toml points mujoco-rs at /opt/mujoco-3.17.0/lib at build time.
#   3. The Python environment of the interoperability tests (deploy/python-env.sh: eclipse-zenoh
#      of the workspace's zenoh version, cbor2, mcap), as the user who ran this script.
# Downloads are cached in ${LFD_CACHE_DIR:-$HOME/.cache/lfd}, so a second run is fast.
# Each step says what it does; a failure names the step and what to try.
set -euo pipefail

MUJOCO_VERSION=3.17.0
MUJOCO_WHEEL="mujoco-${MUJOCO_VERSION}-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl"
MUJOCO_WHEEL_SHA256=d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874
MUJOCO_LIB_SHA256=23496b023ee80fb61ab71167e94bc649f9941710fde96b18bb8204fb332523ad
MUJOCO_PREFIX=/opt/mujoco-${MUJOCO_VERSION}
APT_PACKAGES=(libopencv-dev clang libclang-dev libegl1 libegl-mesa0 libgl1-mesa-dri
    pkg-config python3 python3-pip python3-venv ca-certificates fonts-dejavu-core iproute2 openssl)

step=""
fail() {
    echo "setup: FAILED at step '${step}': $*" >&2
    exit 1
}
trap 'fail "command failed (exit $?) on line $LINENO; fix the cause above and run deploy/setup.sh again"' ERR
say() { echo "setup: $*"; }

# Privileges: apt-get and /opt need root. Re-run through sudo when we are not root.
if [[ $(id -u) -ne 0 ]]; then
    if command -v sudo >/dev/null 2>&1; then
        say "not root: re-running through sudo"
        exec sudo --preserve-env=LFD_CACHE_DIR,HOME "$0" "$@"
    fi
    step="privileges"
    fail "needs root for apt-get and ${MUJOCO_PREFIX}: run it as root, or install sudo"
fi

CACHE_DIR=${LFD_CACHE_DIR:-${HOME:-/root}/.cache/lfd}

# ---------------------------------------------------------------------------------------------
step="debian packages"
missing=()
for p in "${APT_PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done
if ((${#missing[@]})); then
    say "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq || fail "apt-get update failed: check the network and /etc/apt/sources.list"
    apt-get install -y -qq --no-install-recommends "${missing[@]}" \
        || fail "apt-get install ${missing[*]} failed: see the apt output above"
else
    say "Debian packages already installed"
fi

# ---------------------------------------------------------------------------------------------
step="download MuJoCo ${MUJOCO_VERSION} wheel"
mkdir -p "$CACHE_DIR"
wheel="$CACHE_DIR/$MUJOCO_WHEEL"
sha_ok() { [[ -f $1 ]] && echo "$2  $1" | sha256sum --check --status; }
if sha_ok "$wheel" "$MUJOCO_WHEEL_SHA256"; then
    say "MuJoCo wheel cached in $CACHE_DIR"
else
    rm -f "$wheel"
    say "downloading the mujoco==${MUJOCO_VERSION} wheel from the Python package index"
    python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.11 \
        --implementation cp --abi cp311 --platform manylinux_2_28_x86_64 \
        "mujoco==${MUJOCO_VERSION}" -d "$CACHE_DIR" \
        || fail "pip download mujoco==${MUJOCO_VERSION} failed: check that the package index is reachable (pip config list)"
    sha_ok "$wheel" "$MUJOCO_WHEEL_SHA256" \
        || fail "$wheel is missing or its sha256 is not ${MUJOCO_WHEEL_SHA256}: delete it and run again"
fi

# ---------------------------------------------------------------------------------------------
step="install libmujoco into ${MUJOCO_PREFIX}"
lib="$MUJOCO_PREFIX/lib/libmujoco.so.${MUJOCO_VERSION}"
if sha_ok "$lib" "$MUJOCO_LIB_SHA256" && [[ -f $MUJOCO_PREFIX/LICENSE ]] \
    && [[ -L $MUJOCO_PREFIX/lib/libmujoco.so ]]; then
    say "libmujoco ${MUJOCO_VERSION} already installed in $MUJOCO_PREFIX"
else
    say "unpacking libmujoco.so.${MUJOCO_VERSION} and its licences into $MUJOCO_PREFIX"
    mkdir -p "$MUJOCO_PREFIX/lib"
    python3 - "$wheel" "$MUJOCO_PREFIX" "$MUJOCO_VERSION" <<'PY'
import sys, zipfile, os, shutil
wheel, prefix, version = sys.argv[1:4]
members = {
    f"mujoco/libmujoco.so.{version}": f"lib/libmujoco.so.{version}",
    f"mujoco-{version}.dist-info/licenses/LICENSE": "LICENSE",
    f"mujoco-{version}.dist-info/licenses/LICENSES_THIRD_PARTY.md": "LICENSES_THIRD_PARTY.md",
}
with zipfile.ZipFile(wheel) as z:
    for src, dst in members.items():
        out = os.path.join(prefix, dst)
        with z.open(src) as fin, open(out + ".part", "wb") as fout:
            shutil.copyfileobj(fin, fout)
        os.replace(out + ".part", out)
PY
    ln -sfn "libmujoco.so.${MUJOCO_VERSION}" "$MUJOCO_PREFIX/lib/libmujoco.so"
    sha_ok "$lib" "$MUJOCO_LIB_SHA256" || fail "$lib does not have the pinned sha256"
    cat > "$MUJOCO_PREFIX/README" <<EOF
libmujoco ${MUJOCO_VERSION}, unpacked from ${MUJOCO_WHEEL} by deploy/setup.sh.
MuJoCo is Apache-2.0 (LICENSE); third-party notices in LICENSES_THIRD_PARTY.md.
EOF
fi

step="register libmujoco with ldconfig"
conf=/etc/ld.so.conf.d/mujoco-${MUJOCO_VERSION}.conf
if [[ $(cat "$conf" 2>/dev/null) != "$MUJOCO_PREFIX/lib" ]]; then
    echo "$MUJOCO_PREFIX/lib" > "$conf"
fi
ldconfig
[[ $(ldconfig -p) == *"libmujoco.so.${MUJOCO_VERSION}"* ]] \
    || fail "ldconfig does not list libmujoco.so.${MUJOCO_VERSION}: check $conf"

# ---------------------------------------------------------------------------------------------
step="rust toolchain"
if ! command -v cargo >/dev/null 2>&1 && [[ ! -x ${HOME:-/root}/.cargo/bin/cargo ]]; then
    fail "cargo not found: install Rust 1.95 or newer with rustup (https://rustup.rs), then run again"
fi

# ---------------------------------------------------------------------------------------------
step="python environment of the interoperability tests"
here=$(cd "$(dirname "$0")" && pwd)
if [[ -n ${SUDO_USER:-} && $SUDO_USER != root ]]; then
    py=$(sudo -u "$SUDO_USER" -H env LFD_CACHE_DIR="${LFD_CACHE_DIR:-}" "$here/python-env.sh")
else
    py=$("$here/python-env.sh")
fi
say "python environment: $py"

say "done: MuJoCo ${MUJOCO_VERSION} in $MUJOCO_PREFIX, OpenCV $(pkg-config --modversion opencv4 2>/dev/null || echo '?'), cache in $CACHE_DIR"
say "check the environment with: cargo run --release --bin lfd -- doctor"
