#!/usr/bin/env bash
# Vendors uPlot (the dashboard's grip-current chart) into web/static/vendor/uplot/.
#
# The dashboard has no build step and must work on a clinic network without internet access, so
# the library's files are committed rather than fetched by the browser. This script fetches the
# pinned release from the npm registry, checks it against the integrity hash pinned below (the
# same sha512 that `npm view uplot@VERSION dist.integrity` prints), and copies the ES module, the
# stylesheet and the licence. Run it again after changing VERSION and INTEGRITY to upgrade.
#
# Needs: npm (only its `pack` command), openssl, tar. Non-interactive.
set -euo pipefail

VERSION=1.6.32
INTEGRITY=sha512-KIMVnG68zvu5XXUbC4LQEPnhwOxBuLyW1AHtpm6IKTXImkbLgkMy+jabjLgSLMasNuGGzQm/ep3tOkyTxpiQIw==

cd "$(dirname "$0")"
dest=static/vendor/uplot
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# The registry should agree with the pin; a mismatch means the pin or the registry changed.
registry=$(npm view "uplot@$VERSION" dist.integrity)
if [ "$registry" != "$INTEGRITY" ]; then
  echo "vendor.sh: the registry's integrity for uplot@$VERSION is $registry, pinned is $INTEGRITY" >&2
  exit 1
fi

tarball=$(cd "$tmp" && npm pack "uplot@$VERSION" --silent)
actual="sha512-$(openssl dgst -sha512 -binary "$tmp/$tarball" | base64 -w0)"
if [ "$actual" != "$INTEGRITY" ]; then
  echo "vendor.sh: $tarball has integrity $actual, expected $INTEGRITY" >&2
  exit 1
fi

tar -xzf "$tmp/$tarball" -C "$tmp"
mkdir -p "$dest"
rm -f "$dest"/*
cp "$tmp/package/dist/uPlot.esm.js" "$tmp/package/dist/uPlot.min.css" "$tmp/package/LICENSE" "$dest/"
# Which release these files are, for whoever reads the folder without this script.
printf 'uPlot %s from the npm registry (%s), vendored by web/vendor.sh\n' "$VERSION" "$INTEGRITY" >"$dest/VERSION"
echo "vendored uPlot $VERSION into web/$dest"
ls -l "$dest"
