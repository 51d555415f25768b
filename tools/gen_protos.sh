#!/usr/bin/env bash
# Regenerate the Python code for protos/graspd/v1/graspd.proto into client/proto/graspd/v1/.
#
#   tools/gen_protos.sh [OUT_ROOT]      (default OUT_ROOT: client/proto; PYTHON picks the interpreter)
#
# protoc names the generated modules after the proto path, so graspd_pb2_grpc.py imports
# `from graspd.v1 import graspd_pb2`. graspd installs the code inside graspd.client instead
# (graspd.client.proto.graspd.v1), so that the SDK needs no extra top-level package; the one
# sed below rewrites that import. Output is deterministic: tests/client/test_wire.py
# regenerates into a temp dir and compares the bytes with the checked-in files.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT_ROOT="${1:-$REPO/client/proto}"
PYTHON="${PYTHON:-python3}"
PROTO=graspd/v1/graspd.proto
PKG=graspd.client.proto.graspd.v1

TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

cd "$REPO"
"$PYTHON" -m grpc_tools.protoc -Iprotos \
    --python_out="$TMP" --grpc_python_out="$TMP" --pyi_out="$TMP" "$PROTO"

sed -i "s/^from graspd\.v1 import /from ${PKG} import /" "$TMP/graspd/v1/graspd_pb2_grpc.py"
if grep -q '^from graspd\.v1 \|^import graspd\.v1' "$TMP"/graspd/v1/*.py*; then
    echo "gen_protos.sh: an import of graspd.v1 was not rewritten" >&2
    exit 1
fi

mkdir -p "$OUT_ROOT/graspd/v1"
for f in graspd_pb2.py graspd_pb2.pyi graspd_pb2_grpc.py; do
    cp "$TMP/graspd/v1/$f" "$OUT_ROOT/graspd/v1/$f"
done
