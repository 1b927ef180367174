#!/usr/bin/env bash
# Print a CPython 3.13 interpreter (GIL build) for stack 3.13: pyenv's 3.13.x, else python3.13 on PATH.
# Prints nothing and fails when there is none (the Makefile then names what to install).
set -u
candidates=()
if command -v pyenv >/dev/null 2>&1; then
  root=$(pyenv root 2>/dev/null)
  [ -n "$root" ] && candidates+=("$root"/versions/3.13.0/bin/python3.13 "$root"/versions/3.13.*/bin/python3.13)
fi
p=$(command -v python3.13 2>/dev/null) && candidates+=("$p")
candidates+=(/usr/bin/python3.13 /usr/local/bin/python3.13)
for c in "${candidates[@]}"; do
  [ -x "$c" ] || continue
  # the pyenv shim exits non-zero unless a 3.13 version is selected; free-threaded builds are refused
  "$c" -c 'import sys, sysconfig; sys.exit(sys.version_info[:2] != (3, 13) or bool(sysconfig.get_config_var("Py_GIL_DISABLED")))' \
    >/dev/null 2>&1 && { echo "$c"; exit 0; }
done
exit 1
