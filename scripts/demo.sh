#!/usr/bin/env bash
# The main job of the README: sets up .venv if needed, then runs the end-to-end demo on the
# embedded synthetic world (see `python -m pie_agent.cli.demo --help` for options).
source "$(dirname "$0")/_env.sh"
exec python -m pie_agent.cli.demo "$@"
