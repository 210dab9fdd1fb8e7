#!/usr/bin/env bash
# Checks a posecast .deb (./dev package, tests/packaging/package_test.sh):
# control fields (Depends computed by dpkg-shlibdeps, adduser for postinst),
# the files issue 16 lists and none it excludes, the conffile, the maintainer
# scripts, the unit through systemd-analyze verify and lintian (no error) when
# they are installed, and the packaged server's --version.
#   check_deb.sh DEB VERSION [--dpkg-install]
# --dpkg-install (root, no package manager running, posecast not installed):
# also dpkg -i, run /usr/bin/posecast-server --version, dpkg -r (only the
# conffile stays), dpkg --purge (nothing stays but the posecast user).
set -euo pipefail
deb=$(realpath "$1")
version=$2
dpkg_install=${3:-}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fail() { echo "check_deb: FAIL: $*" >&2; exit 1; }
skip() { echo "check_deb: SKIP $*"; }

[ "$(basename "$deb")" = "posecast_${version}_amd64.deb" ] || fail "file name $(basename "$deb")"
field() { dpkg-deb -f "$deb" "$1"; }
[ "$(field Package)" = posecast ] || fail "Package: $(field Package)"
[ "$(field Version)" = "$version" ] || fail "Version: $(field Version)"
[ "$(field Architecture)" = amd64 ] || fail "Architecture: $(field Architecture)"
depends=$(field Depends)
for dep in "adduser" "libc6 (>=" "libstdc++6 (>="; do
  [[ "$depends" == *"$dep"* ]] || fail "Depends lacks '$dep' (dpkg-shlibdeps not run?): $depends"
done

dpkg-deb -c "$deb" | awk '{print $6}' | sed 's|^\./|/|' >"$work/files"
for f in /usr/bin/posecast-server /usr/bin/posecast-client /usr/bin/posecast-loadtest \
         /usr/share/man/man1/posecast-server.1.gz /usr/share/man/man1/posecast-client.1.gz \
         /usr/share/man/man1/posecast-loadtest.1.gz /usr/share/posecast/scenes/example.json \
         /usr/share/posecast/scenes/demo.json /usr/share/posecast/web/posecast.js \
         /usr/share/doc/posecast/copyright /usr/share/doc/posecast/changelog.gz \
         /etc/posecast/scene.json /lib/systemd/system/posecast.service; do
  grep -qxF "$f" "$work/files" || fail "$f is not in the package"
done
! grep -qE '^/usr/share/posecast/web/(test|bench|browser-test)/' "$work/files" || fail "web tests or benchmarks packaged"
! grep -qE '^/usr/local/' "$work/files" || fail "files under /usr/local"

dpkg-deb -e "$deb" "$work/control"
[ "$(cat "$work/control/conffiles")" = /etc/posecast/scene.json ] || fail "conffiles: $(cat "$work/control/conffiles")"
grep -q 'adduser --system --group --no-create-home' "$work/control/postinst" || fail "postinst makes no system user"

dpkg-deb -x "$deb" "$work/root"
got=$("$work/root/usr/bin/posecast-server" --version)
[[ "$got" == "posecast-server $version ("*")" ]] || fail "packaged server --version: $got"
cmp -s "$work/root/etc/posecast/scene.json" "$work/root/usr/share/posecast/scenes/demo.json" ||
  fail "/etc/posecast/scene.json is not the demo scene"

if command -v systemd-analyze >/dev/null; then
  # The packaged unit, pointed at the extracted binary (verify checks that it exists).
  mkdir "$work/unit"
  sed "s|^ExecStart=/usr/bin/|ExecStart=$work/root/usr/bin/|" "$work/root/lib/systemd/system/posecast.service" \
    >"$work/unit/posecast.service"
  out=$(systemd-analyze verify --man=no "$work/unit/posecast.service" 2>&1) || fail "systemd-analyze verify: $out"
  [ -z "$out" ] || fail "systemd-analyze verify warns: $out"
  echo "check_deb: systemd-analyze verify: clean"
else
  skip "systemd-analyze verify: systemd-analyze is not installed"
fi

if command -v lintian >/dev/null; then
  rc=0
  out=$(lintian --fail-on error "$deb" 2>&1) || rc=$?
  grep -v 'running with root privileges' <<<"$out" || true
  [ "$rc" -eq 0 ] || fail "lintian reports errors"
  echo "check_deb: lintian: no errors"
else
  skip "lintian: not installed"
fi

if [ "$dpkg_install" = --dpkg-install ]; then
  if [ "$(id -u)" -ne 0 ]; then
    skip "dpkg -i: not root"
  elif dpkg-query -W -f='${Status}' posecast 2>/dev/null | grep -q installed; then
    skip "dpkg -i: posecast is already installed on this machine; not touching it"
  else
    dpkg -i "$deb" >"$work/dpkg.log" 2>&1 || { cat "$work/dpkg.log" >&2; fail "dpkg -i (package manager busy?)"; }
    got=$(/usr/bin/posecast-server --version)
    getent passwd posecast >/dev/null || fail "no posecast user after install"
    dpkg -r posecast >>"$work/dpkg.log" 2>&1 || fail "dpkg -r"
    [ ! -e /usr/bin/posecast-server ] || fail "/usr/bin/posecast-server left after dpkg -r"
    [ -f /etc/posecast/scene.json ] || fail "the conffile went with dpkg -r (it stays until purge)"
    left=$(grep -vxF -e /etc/posecast/scene.json -e /etc/posecast "$work/files" | grep -v '/$' |
           while read -r f; do [ ! -e "$f" ] || echo "$f"; done)
    [ -z "$left" ] || fail "left after dpkg -r: $left"
    dpkg --purge posecast >>"$work/dpkg.log" 2>&1 || fail "dpkg --purge"
    [ ! -e /etc/posecast ] || fail "/etc/posecast left after purge"
    left=$(find /etc/systemd /var/lib/systemd -name 'posecast*' 2>/dev/null || true)
    [ -z "$left" ] || fail "systemd state left after purge: $left"
    echo "check_deb: dpkg -i / --version ($got) / -r / --purge: clean"
  fi
fi
echo "check_deb: PASS $deb"
