# shellcheck shell=bash
# Environment of the backlash workspace. Use it from any directory with
#     source /path/to/backlash/env.sh
# It activates .venv, sources install/setup.bash (the colcon build of src/)
# and sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless you set it already.
# Build the workspace first with `make setup` (make test/demo/bench do it).

if [ -z "${BASH_VERSION:-}" ]; then
    echo "env.sh: needs bash (install/setup.bash is bash)" >&2
    # shellcheck disable=SC2317
    return 1 2>/dev/null || exit 1
fi
if ! (return 0 2>/dev/null); then
    echo "env.sh: source it ('source env.sh'), don't run it" >&2
    exit 1
fi

# colcon's and venv's scripts read unset variables; don't let a caller's
# `set -u` abort them half-way. Restored at the end.
case $- in *u*) _backlash_nounset=1; set +u ;; *) _backlash_nounset= ;; esac

_backlash_root="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

_backlash_env() {
    local root="$_backlash_root" mode
    if [ ! -x "$root/.venv/bin/python" ] || [ ! -f "$root/install/setup.bash" ]; then
        echo "env.sh: $root is not set up yet: run 'make setup' there first" >&2
        return 1
    fi
    mode="$(cat "$root/.venv/.backlash-mode" 2>/dev/null || echo wheels)"

    if [ "$mode" = wheels ]; then
        if [ -n "${ROS_DISTRO:-}" ]; then
            echo "env.sh: WARNING: a system ROS ($ROS_DISTRO) is sourced, but this workspace was" \
                 "built on the PyPI ROS wheels; mixing them fails in odd ways." \
                 "'make setup' in this shell rebuilds it on the system ROS." >&2
        fi
        # The wheels live in .venv, which has no colcon setup script of its
        # own for install/setup.bash to chain: make ament_index find it.
        case ":${AMENT_PREFIX_PATH:-}:" in
            *":$root/.venv:"*) ;;
            *) export AMENT_PREFIX_PATH="$root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
        esac
    fi
    # system mode: install/setup.bash itself chains the ROS underlay that was
    # sourced at build time, so nothing of the sourced ROS is touched here.

    # shellcheck disable=SC1091
    . "$root/.venv/bin/activate" || return 1
    # shellcheck disable=SC1091
    . "$root/install/setup.bash" || return 1

    export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
    export PYTHONUNBUFFERED=1
}

_backlash_env
_backlash_rc=$?
unset -f _backlash_env
unset _backlash_root
[ -n "$_backlash_nounset" ] && set -u
unset _backlash_nounset
# $_backlash_rc is expanded before eval runs, so it survives its own unset.
eval "unset _backlash_rc; return $_backlash_rc"
