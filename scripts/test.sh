#!/usr/bin/env bash
# Sentinel's whole test suite: installs what it needs, builds, runs every test.
# CI (.ci/run) calls exactly this script. Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# ---- 1. What the suite needs beyond the Rust toolchain -------------------------------------
# Debian packages and Python packages, installed only when missing.
DEB_PACKAGES=(prometheus fonts-dejavu-core)   # prometheus + promtool: rule tests, observability test; the eval plots' font
PIP_PACKAGES=(mcap)   # the independent MCAP reader of sim/tests/mcap_recording.rs

missing_debs=()
for pkg in "${DEB_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing_debs+=("$pkg")
done
if ((${#missing_debs[@]})); then
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "==> installing Debian packages: ${missing_debs[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing_debs[@]}"
fi
missing_pips=()
for pkg in "${PIP_PACKAGES[@]}"; do
  python3 -c "import $pkg" 2>/dev/null || missing_pips+=("$pkg")
done
if ((${#missing_pips[@]})); then
  echo "==> installing Python packages: ${missing_pips[*]}"
  python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore "${missing_pips[@]}"
fi

# ---- Prometheus config and rules (promtool ships with the prometheus package) ---------------
echo "==> promtool check config / check rules / test rules"
promtool check config deploy/prometheus/prometheus.yml
promtool check rules deploy/prometheus/rules/sentinel.rules.yml
(cd deploy/prometheus/rules && promtool test rules sentinel.rules.test.yml)

# ---- 2. Formatting (rustfmt ships with the default rustup profile) --------------------------
if cargo fmt --version >/dev/null 2>&1; then
  echo "==> cargo fmt --check"
  cargo fmt --all -- --check
else
  echo "==> rustfmt not installed, skipping the format check"
fi

# ---- 3. Lints: warnings are errors (clippy ships with the default rustup profile) ----------
if cargo clippy --version >/dev/null 2>&1; then
  echo "==> cargo clippy -D warnings"
  cargo clippy --workspace --release --all-targets --locked -- -D warnings
else
  echo "==> clippy not installed, skipping lints"
fi

# ---- 4. Build and test: one profile, the whole workspace (see the PROFILE NOTE in Cargo.toml)
# The fleet test runs the real binaries as separate processes: build them first, with
# --all-targets so features unify exactly as in `cargo test` and nothing is built twice.
echo "==> cargo build --workspace --release --all-targets"
cargo build --workspace --release --locked --all-targets
echo "==> cargo test --workspace --release"
cargo test --workspace --release --locked

# ---- 5. Layering rules the compiler cannot see (shared/ARCHITECTURE.md) ---------------------
echo "==> dependency layering"
fail=0
# The agent stays small: no ML framework in its normal dependency tree.
if cargo tree --locked -p sentinel-agent -e normal --prefix none | grep -E '^burn(-[a-z-]+)? v'; then
  echo "FAIL: sentinel-agent depends on burn"; fail=1
fi
# protocol sits at the bottom: it depends on no other Sentinel crate.
if cargo tree --locked -p sentinel-protocol -e normal --prefix none | grep -E '^sentinel-' | grep -v '^sentinel-protocol '; then
  echo "FAIL: sentinel-protocol depends on another sentinel crate"; fail=1
fi
# No Zenoh session may ever scout: configs come only from protocol::zenoh_config, which
# switches multicast and gossip scouting off. Any other file naming zenoh and building a
# default Config is a bug.
for f in $(grep -rl --include='*.rs' 'zenoh' protocol model sim telemetry agent trainer cli tests 2>/dev/null); do
  case "$f" in protocol/src/zenoh_config.rs) continue ;; esac
  if grep -nE '(^|[^A-Za-z_])Config::(default|from_file|from_env|from_json5)\(' "$f"; then
    echo "FAIL: $f builds a zenoh Config outside protocol/src/zenoh_config.rs"; fail=1
  fi
done
exit $fail
