#!/usr/bin/env bash
# Idempotent set-up: a Python >= 3.12 virtual environment in .venv with vlash installed
# (editable, with test tools) and its LeRobot plugin distributions (packages/: LeRobot's CLIs
# find vlash_sim and vlash_pi05 by those names). Re-running is a no-op unless a pyproject changed.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

find_python() {
  for py in python3.12 python3.13 python3; do
    if command -v "$py" >/dev/null 2>&1 &&
      "$py" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; then
      command -v "$py"
      return 0
    fi
  done
  # pyenv-managed interpreters (the .python-version file asks for 3.12)
  if command -v pyenv >/dev/null 2>&1; then
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.(1[2-9])' | sort -rV); do
        echo "$(pyenv root)/versions/$v/bin/python"
      return 0
    done
  fi
  return 1
}

stamp=".venv/.vlash-installed"
want="$(cat pyproject.toml packages/*/pyproject.toml | sha256sum | cut -d' ' -f1)"
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi

py="$(find_python)" || { echo "vlash needs Python >= 3.12 (none found on PATH or in pyenv)" >&2; exit 1; }
echo "[vlash] setting up .venv with $("$py" --version) ..." >&2
if ! "$py" -m uv --version >/dev/null 2>&1; then
  "$py" -m pip install --quiet --disable-pip-version-check uv || true
fi
if "$py" -m uv --version >/dev/null 2>&1; then
  [ -x .venv/bin/python ] || "$py" -m uv venv --quiet --python "$py" .venv
  "$py" -m uv pip install --quiet --python .venv/bin/python -e '.[dev]' \
    -e packages/lerobot_robot_vlash -e packages/lerobot_policy_vlash
else
  [ -x .venv/bin/python ] || "$py" -m venv .venv
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -e '.[dev]' \
    -e packages/lerobot_robot_vlash -e packages/lerobot_policy_vlash
fi
echo "$want" > "$stamp"
echo "[vlash] ready: $(.venv/bin/python --version), vlash $(.venv/bin/python -c 'import vlash; print(vlash.__version__)')" >&2
