#!/usr/bin/env bash
# The three Debian packages (sentinel, sentinel-agent, sentinel-trainer), built from the release
# binaries with cargo-deb and taken through what an operator does with dpkg: install, check the
# files, users, permissions and that each binary runs; edit a config, upgrade over the same
# version's next revision and keep the edit; remove (configs stay), purge (configs go, the
# trainer's data stays). Needs root (CI runs as root); called by scripts/test.sh after the build.
#
#   scripts/check-debian-packages.sh [--keep]   # --keep: leave the .deb files in target/debian
#
# Leaves the machine as it found it: every package, user and directory it made is removed.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# cargo-deb, pinned: a new release changes what the packages hold only when this line does.
CARGO_DEB_VERSION=3.8.0
PACKAGES=(sentinel sentinel-agent sentinel-trainer)

fail() { echo "FAIL (debian packages): $*" >&2; exit 1; }

[ "$(id -u)" -eq 0 ] || fail "dpkg -i needs root (run it as root, as CI does)"
for pkg in "${PACKAGES[@]}"; do
  if dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "installed"; then
    fail "$pkg is installed on this machine already: the test would replace it (dpkg -P $pkg first)"
  fi
done
for dir in /etc/sentinel /var/lib/sentinel-agent /var/lib/sentinel-trainer; do
  [ ! -e "$dir" ] || fail "$dir exists on this machine: the test would delete it (it runs on machines without Sentinel)"
done
had_user=$(getent passwd sentinel >/dev/null && echo yes || echo no)
had_group=$(getent group sentinel >/dev/null && echo yes || echo no)

if ! cargo deb --version 2>/dev/null | grep -q "$CARGO_DEB_VERSION"; then
  echo "installing cargo-deb $CARGO_DEB_VERSION"
  cargo install --quiet --locked cargo-deb --version "$CARGO_DEB_VERSION"
fi

out=target/debian
rm -rf "$out" && mkdir -p "$out/r1" "$out/r2"
for pkg in "${PACKAGES[@]}"; do
  for rev in 1 2; do
    cargo deb --quiet --fast -p "$pkg" --no-build --deb-revision "$rev" --output "$out/r$rev/" >/dev/null \
      || fail "cargo deb -p $pkg (revision $rev)"
  done
done
deb() { ls "$out/r$1/$2"_*.deb; }

keep=${1:-}
cleanup() {
  dpkg -P "${PACKAGES[@]}" >/dev/null 2>&1 || true
  rm -rf /var/lib/sentinel-trainer /var/lib/sentinel-agent /etc/sentinel
  [ "$had_user" = yes ] || deluser --quiet --system sentinel >/dev/null 2>&1 || true
  [ "$had_group" = yes ] || delgroup --quiet --system sentinel >/dev/null 2>&1 || true
  [ "$keep" = --keep ] || rm -rf "$out"
}
trap cleanup EXIT

# ---- install --------------------------------------------------------------------------------
dpkg -i $(deb 1 sentinel) $(deb 1 sentinel-agent) $(deb 1 sentinel-trainer) </dev/null >/dev/null \
  || fail "dpkg -i of revision 1"
for pkg in "${PACKAGES[@]}"; do
  [ "$(dpkg-query -W -f='${Status}' "$pkg")" = "install ok installed" ] || fail "$pkg not installed"
done
unit_dir=$(dirname "$(dpkg -L sentinel-agent | grep 'sentinel-agent\.service$')")
for file in /usr/bin/sentinel /usr/bin/sentinel-agent /usr/bin/sentinel-trainer \
  /etc/sentinel/agent.toml /etc/sentinel/trainer.toml /etc/sentinel/router.json5 \
  "$unit_dir/sentinel-agent.service" "$unit_dir/sentinel-trainer.service" "$unit_dir/sentinel-router.service" \
  /usr/share/doc/sentinel-agent/examples/placement.conf /usr/share/doc/sentinel/README.md; do
  [ -e "$file" ] || fail "$file is missing after install"
done
grep -q '^ExecStart=/usr/bin/sentinel-agent ' "$unit_dir/sentinel-agent.service" \
  || fail "the agent's unit does not run the packaged binary"
for conf in agent.toml:sentinel-agent trainer.toml:sentinel-trainer router.json5:sentinel; do
  dpkg-query -W -f='${Conffiles}' "${conf#*:}" | grep -q "/etc/sentinel/${conf%%:*}" \
    || fail "/etc/sentinel/${conf%%:*} is not a conffile of ${conf#*:}"
done
getent passwd sentinel >/dev/null || fail "no user sentinel"
getent passwd sentinel-router >/dev/null || fail "no user sentinel-router"
id -nG sentinel-router | tr ' ' '\n' | grep -qx sentinel || fail "sentinel-router is not in group sentinel"
[ "$(stat -c %U:%G:%a /etc/sentinel)" = "sentinel:sentinel:750" ] \
  || fail "/etc/sentinel is $(stat -c %U:%G:%a /etc/sentinel), not sentinel:sentinel:750"
for state in /var/lib/sentinel-agent /var/lib/sentinel-trainer; do
  [ "$(stat -c %U "$state")" = sentinel ] || fail "$state is not owned by sentinel"
done
for bin in sentinel sentinel-agent sentinel-trainer; do
  "/usr/bin/$bin" --version | grep -q "^$bin " || fail "$bin --version"
  "/usr/bin/$bin" --help | grep -q "Usage: $bin" || fail "$bin --help"
done
# The installed layout works for the service user: the signing key lands where the unit reads it.
runuser -u sentinel -- /usr/bin/sentinel-trainer keygen --out /etc/sentinel/trainer.key >/dev/null \
  || fail "sentinel-trainer keygen as the service user"
[ "$(stat -c %U:%a /etc/sentinel/trainer.key)" = "sentinel:600" ] || fail "trainer.key is not sentinel's, mode 0600"

# ---- upgrade over itself, an edited config kept ---------------------------------------------
echo '# edited by the operator' >>/etc/sentinel/agent.toml
key_before=$(sha256sum /etc/sentinel/trainer.key)
dpkg -i $(deb 2 sentinel) $(deb 2 sentinel-agent) $(deb 2 sentinel-trainer) </dev/null >/dev/null \
  || fail "dpkg -i of revision 2 over revision 1"
for pkg in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Version}' "$pkg" | grep -q -- '-2$' || fail "$pkg is not at revision 2 after the upgrade"
done
tail -n 1 /etc/sentinel/agent.toml | grep -q 'edited by the operator' || fail "the upgrade overwrote an edited agent.toml"
[ "$(sha256sum /etc/sentinel/trainer.key)" = "$key_before" ] || fail "the upgrade touched the signing key"
[ "$(stat -c %U:%G:%a /etc/sentinel)" = "sentinel:sentinel:750" ] || fail "the upgrade changed /etc/sentinel's owner or mode"

# ---- remove, then purge ---------------------------------------------------------------------
dpkg -r "${PACKAGES[@]}" >/dev/null || fail "dpkg -r"
for file in /usr/bin/sentinel /usr/bin/sentinel-agent /usr/bin/sentinel-trainer "$unit_dir/sentinel-agent.service"; do
  [ ! -e "$file" ] || fail "$file is left after dpkg -r"
done
[ -e /etc/sentinel/agent.toml ] || fail "dpkg -r deleted a config (it must stay until purge)"
dpkg -P "${PACKAGES[@]}" >/dev/null 2>&1 || fail "dpkg -P"
for pkg in "${PACKAGES[@]}"; do
  status=$(dpkg-query -W -f='${db:Status-Status}' "$pkg" 2>/dev/null || true)
  [ -z "$status" ] || [ "$status" = not-installed ] || fail "$pkg is $status after purge"
done
for file in /etc/sentinel/agent.toml /etc/sentinel/trainer.toml /etc/sentinel/router.json5 /var/lib/sentinel-agent; do
  [ ! -e "$file" ] || fail "$file is left after dpkg -P"
done
[ -d /var/lib/sentinel-trainer ] || fail "purge deleted the trainer's data directory (it must be kept)"
! getent passwd sentinel-router >/dev/null || fail "the router's user is left after purge"
echo "debian packages: ${PACKAGES[*]} install, upgrade keeping an edited config, remove and purge cleanly"
