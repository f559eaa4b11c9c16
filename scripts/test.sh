#!/usr/bin/env bash
# The test command of the README: sets up .venv if needed, then runs the whole suite.
source "$(dirname "$0")/_env.sh"
exec python -m pytest -q -n 2 "$@"
