#!/usr/bin/env bash
# The SocketCAN tier as CI runs it: set the VM up, byte-compile on the host (the guest would write
# .pyc through 9p, slowly), run `pytest -m socketcan tests/socketcan` in the VM, then judge the
# junit XML: fail when the guest pytest failed, wrote nothing, ran 0 tests or skipped for lack of
# vcan0. Run from anywhere; results in .cache/vm-tier/ of the repo.
#   socketcan-tier.sh [extra pytest args...]
set -uo pipefail
cd "$(dirname "$0")/../.."
py=${PYTHON:-.venv/bin/python}
res=.cache/vm-tier
t0=$(date +%s)

deploy/vcan-vm/run-in-vm.sh --setup || { echo "socketcan-tier: VM setup failed"; exit 1; }
"$py" -m compileall -q sim_plant controller drivers bench tests >/dev/null \
  || { echo "socketcan-tier: byte-compiling the sources failed"; exit 1; }
# numba's machine code for the guest, compiled here (minutes of emulated CPU in the guest):
# portable code (NUMBA_CPU_NAME=generic), which the guest loads from the work tree's cache
NUMBA_CPU_NAME=generic "$py" -c "from bench.sweep.cases import warm; warm()" \
  || echo "socketcan-tier: warning: numba's cache not warmed for the guest (it compiles there)"
rm -rf "$res" && mkdir -p "$res"

# The runner's own contract, on every run: the command's exit status and its stdout and stderr
# come back, each on its own descriptor.
out=$(deploy/vcan-vm/run-in-vm.sh --timeout 300 -- sh -c 'echo runner-out; echo runner-err >&2; exit 7' \
      2>"$res/selfcheck.err")
src=$?
if [ "$src" != 7 ] || [ "$out" != runner-out ] || ! grep -qx runner-err "$res/selfcheck.err"; then
  echo "socketcan-tier: FAILED: run-in-vm.sh self-check (exit $src, want 7; stdout '$out'; stderr in $res/selfcheck.err)"
  exit 1
fi

# Virtual time: the two-process real-time drop (bench-run + sim-plant) needs a guest clock that
# host load cannot stall; it costs the rest of the tier about 2x in wall time.
deploy/vcan-vm/run-in-vm.sh --timeout "${DROPBENCH_VM_TIER_TIMEOUT:-1800}" --keep-console "$res/console.log" \
  --virtual-time -- \
  env PYTHONDONTWRITEBYTECODE=1 NUMBA_CPU_NAME=generic DROPBENCH_REQUIRE_VCAN=1 DROPBENCH_VM_RESULTS="$res" \
  "$py" -m pytest -p no:cacheprovider --color=no -m socketcan tests/socketcan \
  --junitxml="$res/junit.xml" "$@"
rc=$?
t1=$(date +%s)

summary=$("$py" deploy/vcan-vm/junit_summary.py "$res/junit.xml")
src=$?
echo "socketcan-tier: $summary"
echo "socketcan-tier: VM tier took $((t1 - t0)) s (setup, boot and tests)"
if [ "$rc" -ne 0 ]; then
  echo "socketcan-tier: FAILED (VM run exit $rc; guest console in $res/console.log)"
  exit 1
fi
[ "$src" -eq 0 ] || { echo "socketcan-tier: FAILED (see counts above)"; exit 1; }
echo "socketcan-tier: passed"
