#!/usr/bin/env bash
# Sentinel's whole test suite: installs what it needs, builds, runs every test.
# CI (.ci/run) calls exactly this script. Exits non-zero on any failure; every check it
# cannot run (a missing tool it failed to install) is a failure, never a silent skip.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

step() { echo "==> [$(date -u +%H:%M:%S), ${SECONDS}s in] $*"; }
fail() { echo "FAIL: $*" >&2; exit 1; }

# ---- 1. What the suite needs beyond the Rust toolchain -------------------------------------
# Debian packages and Python packages, installed only when missing.
DEB_PACKAGES=(prometheus fonts-dejavu-core openssl)   # prometheus + promtool: rule tests, observability test; the eval plots' font; openssl verifies the PKI's certificates
# Python packages as module=package: the independent MCAP reader of sim/tests/mcap_recording.rs;
# ROS 2 CDR and rosbag2 writing (ros2/tests/rosbags_cdr.rs, tests/tests/ros2.rs); Zenoh's own
# Python API, the stand-in ROS 2 robot's publisher (tests/tests/ros2.rs); MuJoCo, the UR arms'
# descriptions (no Python module: checked by its distribution) and pyarrow for the second data
# source (tools/physics-arm, dataset/tests/physics_arm_files.rs).
PIP_PACKAGES=(mcap=mcap rosbags=rosbags zenoh=eclipse-zenoh==1.10.2 mujoco=mujoco
  pyarrow=pyarrow @example-robot-data=example-robot-data)

missing_debs=()
for pkg in "${DEB_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing_debs+=("$pkg")
done
if ((${#missing_debs[@]})); then
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  step "installing Debian packages: ${missing_debs[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing_debs[@]}"
fi
missing_pips=()
installed() { # a module to import, or @distribution for a package without one
  case "$1" in
    @*) python3 -c "import importlib.metadata as m; m.version('${1#@}')" 2>/dev/null ;;
    *) python3 -c "import $1" 2>/dev/null ;;
  esac
}
for entry in "${PIP_PACKAGES[@]}"; do
  installed "${entry%%=*}" || missing_pips+=("${entry#*=}")
done
if ((${#missing_pips[@]})); then
  step "installing Python packages: ${missing_pips[*]}"
  python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore "${missing_pips[@]}"
fi
# rustfmt and clippy: part of the default rustup profile, added when a minimal one lacks them.
for component in rustfmt clippy; do
  tool=$([ "$component" = rustfmt ] && echo fmt || echo clippy)
  if ! cargo "$tool" --version >/dev/null 2>&1; then
    step "installing the $component component"
    rustup component add "$component" || true
  fi
  cargo "$tool" --version >/dev/null 2>&1 || fail "cargo $tool is not available and could not be installed"
done

# ---- 2. Prometheus config and rules (promtool ships with the prometheus package) ------------
step "promtool check config / check rules / test rules"
promtool check config deploy/prometheus/prometheus.yml
promtool check rules deploy/prometheus/rules/sentinel.rules.yml
(cd deploy/prometheus/rules && promtool test rules sentinel.rules.test.yml)

# ---- 2b. Formatting ------------------------------------------------------------------------
step "cargo fmt --check"
cargo fmt --all -- --check

# ---- 3. Build: one profile, the whole workspace (see the PROFILE NOTE in Cargo.toml) --------
# The fleet tests run the real binaries as separate processes: build them first, with
# --all-targets so features unify exactly as in `cargo test` and nothing is built twice.
step "cargo build --workspace --release --all-targets"
cargo build --workspace --release --locked --all-targets

# The README's demo command must reuse this build (tests/Cargo.toml, SHARED-BUILD NOTE):
# building the binaries as `cargo run --release --bin ...` does must compile nothing.
step "the demo's build is this build"
rebuilt=$(cargo build --release --locked --bin sentinel --bin sentinel-agent --bin sentinel-trainer 2>&1 | grep -E '^\s*Compiling ' || true)
[ -z "$rebuilt" ] || fail "cargo run --release --bin sentinel would rebuild:
$rebuilt"

# ---- 4. Lints: warnings are errors. After the build: clippy's check reuses the build's proc
# macros and build scripts (run first on a cold tree, both passes took 388 s; after the build,
# 117 s).
step "cargo clippy -D warnings"
cargo clippy --workspace --release --all-targets --locked -- -D warnings
# No function over 120 lines (clippy.toml) outside tests: libraries, binaries and examples are
# checked without --tests, so test modules and test targets are left out.
step "cargo clippy too_many_lines outside tests"
cargo clippy --workspace --release --lib --bins --examples --locked -- -D warnings -D clippy::too_many_lines

# ---- 5. Tests ----------------------------------------------------------------------------------
step "cargo test --workspace --release"
cargo test --workspace --release --locked
step "tools/physics-arm: the MuJoCo arm's physics (python3 -m unittest)"
PYTHONPATH=tools/physics-arm python3 -m unittest discover -s tools/physics-arm/tests

# ---- 5b. Debian packages: built from this build, installed, upgraded and removed with dpkg ----
# (root only: CI runs as root; elsewhere through sudo).
step "Debian packages: install, upgrade, remove (scripts/check-debian-packages.sh)"
if [ "$(id -u)" -eq 0 ]; then
  scripts/check-debian-packages.sh
else
  sudo env "PATH=$PATH" scripts/check-debian-packages.sh
fi

# ---- 6. API docs: broken intra-doc links and other rustdoc warnings are errors ---------------
step "cargo doc --workspace --no-deps (RUSTDOCFLAGS=-D warnings)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --release --no-deps --locked

# ---- 7. Layering rules the compiler cannot see (docs/ARCHITECTURE.md) -------------------------
step "dependency layering"
layering=0
deps_of() { # the sentinel crates a crate depends on (normal edges), itself excluded
  cargo tree --locked -p "$1" -e normal --prefix none "${@:2}" | awk '{print $1}' | grep '^sentinel-' | grep -vx "$1" | sort -u
}
only() { # crate allowed...: fails when the crate depends on any other sentinel crate
  local crate=$1; shift
  local extra
  extra=$(deps_of "$crate" | grep -vxF -f <(printf '%s\n' "$@") || true)
  if [ -n "$extra" ]; then echo "FAIL: $crate depends on $(echo $extra)"; layering=1; fi
}
only sentinel-protocol
only sentinel-net sentinel-protocol
only sentinel-ros2 sentinel-protocol
only sentinel-scorer sentinel-protocol
only sentinel-dataset sentinel-protocol sentinel-ros2
only sentinel-sim sentinel-protocol sentinel-dataset sentinel-ros2
only sentinel-model sentinel-protocol sentinel-scorer sentinel-dataset sentinel-ros2
only sentinel-telemetry
only sentinel-agent sentinel-protocol sentinel-net sentinel-scorer sentinel-dataset sentinel-ros2 sentinel-telemetry sentinel-sim
only sentinel-trainer sentinel-protocol sentinel-net sentinel-dataset sentinel-ros2 sentinel-model sentinel-scorer sentinel-telemetry
# The ground floor is only the contract: the protocol and every crate that is not a network
# process (scorer, ROS 2 messages, data sets, simulator, model) link no Zenoh and no async
# runtime at any depth; the network runtime is sentinel-net's alone.
for crate in sentinel-protocol sentinel-scorer sentinel-ros2 sentinel-dataset sentinel-sim sentinel-model; do
  if cargo tree --locked -p "$crate" -e normal --prefix none | grep -E '^(zenoh(-[a-z0-9-]+)?|tokio) v'; then
    echo "FAIL: $crate links zenoh or tokio"; layering=1
  fi
done
# The agent stays small: no ML framework in its tree; without its `sim` feature, no simulator.
if cargo tree --locked -p sentinel-agent -e normal --prefix none | grep -E '^burn(-[a-z-]+)? v'; then
  echo "FAIL: sentinel-agent depends on burn"; layering=1
fi
if deps_of sentinel-agent --no-default-features | grep -qx sentinel-sim; then
  echo "FAIL: sentinel-agent without its sim feature still links sentinel-sim"; layering=1
fi
# The data-set crate carries no ML framework.
if cargo tree --locked -p sentinel-dataset -e normal --prefix none | grep -E '^burn(-[a-z-]+)? v'; then
  echo "FAIL: sentinel-dataset depends on burn"; layering=1
fi
# No Zenoh session may ever scout: configs come only from sentinel-net's config module, which
# switches multicast and gossip scouting off. Any other file naming zenoh and building a
# default Config is a bug.
for f in $(grep -rl --include='*.rs' 'zenoh' protocol net ros2 scorer dataset model sim telemetry agent trainer cli tests 2>/dev/null); do
  case "$f" in net/src/config/*.rs) continue ;; esac
  if grep -nE '(^|[^A-Za-z0-9_])Config::(default|from_file|from_env|from_json5)\(' "$f"; then
    echo "FAIL: $f builds a zenoh Config outside net/src/config/"; layering=1
  fi
done
# The Python clients the tests drive (eclipse-zenoh) start from zenoh's default config, whose
# multicast scouting is on: each must switch scouting off before it opens a session.
for f in $(grep -l 'zenoh.open' tests/python/*.py 2>/dev/null); do
  for setting in scouting/multicast/enabled scouting/gossip/enabled; do
    grep -q "\"$setting\", \"false\"" "$f" || { echo "FAIL: $f opens a zenoh session without $setting = false"; layering=1; }
  done
done
# No import circle between the modules of any crate, no file over 600 lines of non-test code.
step "module structure"
python3 scripts/check-structure.py || layering=1
[ "$layering" -eq 0 ] || fail "layering rules broken"
echo "all checks passed in ${SECONDS}s"
