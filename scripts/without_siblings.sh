#!/usr/bin/env bash
# Runs a command with every folder beside the repository clone hidden, so that a test, script or
# build step that reads outside the repository fails instead of passing by luck.
#
#   scripts/without_siblings.sh COMMAND [ARGS…]
#
# As root (CI, these machines) it enters a private mount namespace (unshare -m) and mounts an
# empty read-only tmpfs over each sibling folder; nothing outside the namespace changes. Without
# the rights for that it says so on stderr and runs the command as it is (tests/standalone.rs
# still checks that no tracked file names a path outside the repository).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd -P)"
parent="$(dirname "$repo")"

if [[ "${PREFHRL_SIBLINGS_HIDDEN:-}" == 1 ]]; then
  # In a system folder (/, the temp dir, a home) only the task-notes folder `shared` is hidden:
  # the others (iceoryx2's files in /tmp, say) belong to the machine, not to a neighbour.
  case "$parent" in
    /|/tmp|/var/tmp|/root|/home|/dev/shm|"${TMPDIR:-/tmp}") siblings=("$parent/shared/") ;;
    *) siblings=("$parent"/*/ "$parent"/.[!.]*/) ;;
  esac
  for d in "${siblings[@]}"; do
    d="${d%/}"
    [[ -d "$d" && "$(cd "$d" && pwd -P)" != "$repo" ]] || continue
    mount -t tmpfs -o ro,size=1m prefhrl-hidden "$d"
    echo "without_siblings: hid $d" >&2
  done
  exec "$@"
fi

if [[ "$(id -u)" == 0 ]] && unshare -m --propagation private true 2>/dev/null; then
  PREFHRL_SIBLINGS_HIDDEN=1 exec unshare -m --propagation private "$0" "$@"
fi
echo "without_siblings: cannot make a private mount namespace here; running with the siblings visible" >&2
exec "$@"
