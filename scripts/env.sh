# Sourced by the other scripts: the virtual environment and a loopback-only ROS 2 set-up.
# Nothing leaves loopback: DDS discovery stays on localhost, each run gets a domain of its own.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${WALKASSIST_VENV:-$ROOT/.venv}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 1 ))}"
export PYTHONDONTWRITEBYTECODE=1
export MPLBACKEND=Agg

bootstrap() {
  local stamp="$VENV/.walkassist-stamp" want
  want="$(cat "$ROOT/requirements.txt" "$ROOT/setup.py" | sha256sum | cut -d' ' -f1)"
  if [ -x "$VENV/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    return 0
  fi
  local py="${PYTHON:-}"
  if [ -z "$py" ]; then
    for cand in python3.12 python3.13 python3.11 python3; do
      if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
        py="$cand"; break
      fi
    done
  fi
  if [ -z "$py" ]; then
    echo "walkassist: Python 3.11 or newer is needed (set PYTHON=/path/to/python3)" >&2
    exit 1
  fi
  echo "walkassist: creating the virtual environment $VENV with $("$py" --version) (first run only)" >&2
  "$py" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -qq --upgrade pip >&2
  "$VENV/bin/python" -m pip install -qq -r "$ROOT/requirements.txt" >&2
  "$VENV/bin/python" -m pip install -qq --no-deps -e "$ROOT" >&2
  echo "$want" > "$stamp"
}
