#!/usr/bin/env bash
# Type-check racer5 as it installs. The layers live in top-level folders (sim/, learn/, ...) mapped to
# racer5.sim, racer5.learn, ... by pyproject's package-dir, which mypy cannot follow in the source tree:
# stage the package as pip lays it out, check it there, and report the paths in the source tree.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
python=$(command -v "${PYTHON:-python}")
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
# setuptools builds in the source tree: leave no build/ or racer5.egg-info/ behind (a later
# `python -m pytest` from the repository root would find that egg-info as the installed racer5)
leftovers=()
for d in build racer5.egg-info; do [[ -e "$repo/$d" ]] || leftovers+=("$repo/$d"); done
"$python" -m pip install --quiet --no-deps --target "$stage" "$repo" 2>/dev/null
[[ ${#leftovers[@]} -eq 0 ]] || rm -rf "${leftovers[@]}"
cd "$stage"
status=0
"$python" -m mypy --config-file "$repo/pyproject.toml" -p racer5 > "$stage/mypy.out" 2>&1 || status=$?
sed -E 's#^racer5/(sim|models|acquisition|learn|assets)/#\1/#' "$stage/mypy.out"
exit $status
