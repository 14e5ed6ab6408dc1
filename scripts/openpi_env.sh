#!/usr/bin/env bash
# Idempotent: a separate virtual environment in .venv-openpi with openpi's own PyPI packages
# (openpi-client, and openpi-server: openpi's WebsocketPolicyServer), for the interop tests.
# Its own environment because openpi-client pins numpy < 2 (vlash's environment has numpy 2)
# and imports typing_extensions without declaring it.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
want="openpi-client==0.1.2 openpi-server==0.1.0 typing_extensions"
stamp=".venv-openpi/.vlash-installed"
if [ -x .venv-openpi/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
py=.venv/bin/python  # made by scripts/bootstrap.sh; only its uv (or venv) is used
if "$py" -m uv --version >/dev/null 2>&1; then
  [ -x .venv-openpi/bin/python ] || "$py" -m uv venv --quiet --python "$py" .venv-openpi
  # shellcheck disable=SC2086
  "$py" -m uv pip install --quiet --python .venv-openpi/bin/python $want
else
  [ -x .venv-openpi/bin/python ] || "$py" -m venv .venv-openpi
  # shellcheck disable=SC2086
  .venv-openpi/bin/python -m pip install --quiet --disable-pip-version-check $want
fi
echo "$want" > "$stamp"
