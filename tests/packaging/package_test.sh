#!/usr/bin/env bash
# Issue 16: build the .deb from this build tree (cpack, as ./dev package does
# from its own hardened build) into a temporary directory and check it.
#   package_test.sh BUILD_DIR SOURCE_DIR PROJECT_VERSION
set -euo pipefail
build=$(cd "$1" && pwd)
source_dir=$(cd "$2" && pwd)
version=$3
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
(cd "$out" && cpack -G DEB --config "$build/CPackConfig.cmake" -B "$out" >cpack.log 2>&1) ||
  { cat "$out/cpack.log" >&2; echo "package_test: FAIL: cpack" >&2; exit 1; }
"$source_dir/tools/check_deb.sh" "$out/posecast_${version}_amd64.deb" "$version" ${POSECAST_DPKG_INSTALL_TEST:+--dpkg-install}
