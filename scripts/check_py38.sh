#!/usr/bin/env bash
# Python 3.8 compatibility check (robot laptops run Noetic): vermin over every .py file of the
# repository (outside .venv and catkin's build/devel/install) and over the extension-less node
# scripts with a python shebang in catkin_ws/src/*/nodes and */scripts. Fails on any violation.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

mapfile -t files < <(find . \( -path ./.git -o -path ./.venv -o -path ./catkin_ws/build \
    -o -path ./catkin_ws/devel -o -path ./catkin_ws/install -o -name __pycache__ \) -prune \
    -o -type f -name '*.py' -print | sort)
for f in catkin_ws/src/*/nodes/* catkin_ws/src/*/scripts/*; do
  if [ -f "$f" ] && [[ "$f" != *.py ]] && head -n 1 "$f" | grep -q '^#!.*python'; then
    files+=("$f")
  fi
done

echo "[py38] vermin: ${#files[@]} files, target Python 3.8"
.venv/bin/vermin --target=3.8- --no-tips --violations --eval-annotations -q "${files[@]}" \
  || { echo "[py38] FAILED: the files above need a newer Python than 3.8" >&2; exit 1; }
echo "[py38] ok"
