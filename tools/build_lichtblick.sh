#!/usr/bin/env bash
# Build Lichtblick's web app (the open-source Foxglove Studio fork, MPL-2.0) from source, for
# tools/foxglove_screenshot.py. NOT part of .ci/run or the tests: ~1.6 GB of node_modules and yarn cache, a
# webpack build of minutes. Run it outside the checkout; nothing here is committed.
#
#   tools/build_lichtblick.sh DIR [GIT_SOURCE]     # → DIR/lichtblick/web/.webpack (static files)
#
# GIT_SOURCE: a clone or URL of lichtblick-suite/lichtblick (default: the project's GitHub URL).
# Needs git, node >= 20 with corepack, and an npm registry (npm's configured one).
#
# Pinned to tag v1.24.3, the newest whose dependencies the registry this was made with had
# (v1.27+ wanted @lichtblick/rosbag2 1.0.7, @lichtblick/tsconfig 1.1.2, flatbuffers_reflection 1.3.0
# that it lacked); its WebSocket client offers both foxglove.websocket.v1 and foxglove.sdk.v1 (the
# subprotocol foxglove-sdk 0.30's server speaks). Local changes, none to the app's behaviour:
#   * package.json resolutions: @electron/node-gyp from the registry instead of a git commit (desktop
#     only), @foxglove/schemas 1.9.0 → 1.12.0 and @lichtblick/tsconfig 1.0.2 → 1.0.0 (versions missing there);
#   * no ForkTsChecker type check in webpack (it only costs time), a development build (no minifier).
set -euo pipefail
DIR=${1:?usage: build_lichtblick.sh DIR [GIT_SOURCE]}
SRC=${2:-https://github.com/lichtblick-suite/lichtblick.git}
TAG=v1.24.3
mkdir -p "$DIR"
DIR=$(cd "$DIR" && pwd)
if [ ! -d "$DIR/lichtblick/.git" ]; then
  git clone -q --no-checkout "$SRC" "$DIR/lichtblick"
fi
cd "$DIR/lichtblick"
# a partial mirror may lack a few test-fixture blobs (*.bag, *.afdesign): the build needs none of them
git -c advice.detachedHead=false checkout -q -f "$TAG" 2>/dev/null || true
[ "$(git rev-parse HEAD)" = "$(git rev-parse "$TAG^{commit}")" ] || { echo "build_lichtblick: cannot check out $TAG" >&2; exit 1; }

node - <<'EOF'
const fs = require("fs");
const p = JSON.parse(fs.readFileSync("package.json", "utf8"));
Object.assign(p.resolutions, {"@electron/node-gyp": "npm:10.2.0-electron.1",
                              "@foxglove/schemas": "1.12.0", "@lichtblick/tsconfig": "1.0.0"});
fs.writeFileSync("package.json", JSON.stringify(p, null, 2) + "\n");
const w = "packages/suite-base/webpack.ts";
let s = fs.readFileSync(w, "utf8");
const a = s.indexOf("      new ForkTsCheckerWebpackPlugin({"), b = s.indexOf("      }),\n    ],\n    node:");
if (a >= 0 && b > a) {
  s = s.slice(0, a) + "      // (no type check in this local build)\n" + s.slice(b + "      }),\n".length);
  fs.writeFileSync(w, s);
}
EOF

REGISTRY=$(npm config get registry)
export COREPACK_NPM_REGISTRY=${REGISTRY%/} COREPACK_ENABLE_DOWNLOAD_PROMPT=0 COREPACK_HOME="$DIR/corepack"
export YARN_NPM_REGISTRY_SERVER=${REGISTRY%/} YARN_ENABLE_TELEMETRY=0 YARN_ENABLE_PROGRESS_BARS=0
export ELECTRON_SKIP_BINARY_DOWNLOAD=1 PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 PUPPETEER_SKIP_DOWNLOAD=1 HUSKY=0
export TS_NODE_TRANSPILE_ONLY=true NODE_OPTIONS=--max-old-space-size=8192   # ts-node: webpack.config.ts unchecked too
nice -n 19 ionice -c3 corepack yarn install
nice -n 19 ionice -c3 corepack yarn web:build:dev
ls -d "$DIR/lichtblick/web/.webpack/index.html"
