#!/usr/bin/env bash
# Makes (once) a Python venv with ROBOTIS's dynamixel-sdk at the pinned version, and prints the
# path of its python. Usage: tests/sdk/venv.sh VENV_DIR
set -euo pipefail
venv="$1"
here="$(cd "$(dirname "$0")" && pwd)"
stamp="$venv/installed-requirements.txt"
if ! cmp -s "$here/requirements.txt" "$stamp" 2>/dev/null; then
  python3 -m venv "$venv" >&2
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -r "$here/requirements.txt" >&2
  cp "$here/requirements.txt" "$stamp"
fi
echo "$venv/bin/python"
