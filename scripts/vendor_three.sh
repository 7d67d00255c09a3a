#!/usr/bin/env bash
# Vendor three.js for the browser viewer (GET /viewer): a pinned release from the npm registry, with its
# licence, into service/serving/viewer/vendor/ (git-ignored). The page loads it from the server itself,
# never from a CDN. Needs the npm client (scripts/bootstrap.sh installs Debian's npm when it is absent).
# Usage: scripts/vendor_three.sh
set -euo pipefail
cd "$(dirname "$0")/.."

THREE_VERSION=0.187.0
# sha512 of three-$THREE_VERSION.tgz, the registry's dist.integrity in hex: a re-published or altered
# tarball stops the script instead of landing in the image.
THREE_SHA512=422bbb47e0a687c0acb59b18d6e24e4969d595fa3b66d34b57b985f0996d9372c1dc0b43bbd71166572744a90093c638cfa28ac37e73ed8ed4addee3598f1eb4
DEST=service/serving/viewer/vendor

command -v npm >/dev/null || { echo "vendor_three.sh: npm is needed (apt-get install npm)" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# --ignore-scripts: a tarball is only downloaded, nothing of it runs.
(cd "$work" && npm pack --silent --ignore-scripts "three@${THREE_VERSION}" >/dev/null)
tarball="$work/three-${THREE_VERSION}.tgz"
echo "${THREE_SHA512}  ${tarball}" | sha512sum --check --quiet - \
  || { echo "vendor_three.sh: $tarball does not have the pinned sha512" >&2; exit 1; }
tar -xzf "$tarball" -C "$work" package/LICENSE package/build/three.module.js package/build/three.core.js \
  package/examples/jsm/controls/OrbitControls.js

staged="$work/vendor"
mkdir -p "$staged"
cp "$work/package/LICENSE" "$work/package/build/three.module.js" "$work/package/build/three.core.js" "$staged/"
# The addon imports the bare specifier 'three', which a browser resolves only through an import map;
# pointing it at the file beside it keeps every path relative, so the page also works behind a path prefix.
sed "s#from 'three';#from './three.module.js';#" "$work/package/examples/jsm/controls/OrbitControls.js" \
  > "$staged/OrbitControls.js"
grep -q "from './three.module.js';" "$staged/OrbitControls.js" \
  || { echo "vendor_three.sh: OrbitControls.js no longer imports 'three' as expected" >&2; exit 1; }
echo "three ${THREE_VERSION} (npm), MIT licence: see LICENSE" > "$staged/VERSION"

rm -rf "$DEST"
mkdir -p "$(dirname "$DEST")"
mv "$staged" "$DEST"
echo "vendored three ${THREE_VERSION} into $DEST"
