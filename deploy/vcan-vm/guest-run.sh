#!/bin/bash
# Stage 2, PID 1 of the guest after switch_root, run by the host's own bash on the host's root
# (read-only 9p + tmpfs overlay). Sets up the few mounts and the CAN links, runs the job's command
# in the host's environment with its output on ttyS1/ttyS2 (the caller's stdout/stderr), writes the
# exit status into the job share and ends the VM. Messages for the console go to ttyS0.
job=/run/dropbench-job
say() { echo "dropbench-vm: $*" >/dev/ttyS0; }
finish() {
  echo "$1" >"$job/status.tmp" && mv "$job/status.tmp" "$job/status"
  sync
  umount "$job" 2>/dev/null
  # -no-reboot on the qemu side turns this immediate reboot into the end of qemu.
  echo b >/proc/sysrq-trigger
  sleep 10
}
fail() { say "guest: $*"; echo "dropbench-vm: guest: $*" >"$job/guest-error"; finish 125; }

mount -t devpts -o ptmxmode=0666 devpts /dev/pts 2>/dev/null || { mkdir -p /dev/pts && mount -t devpts devpts /dev/pts; }
mkdir -p /dev/shm && mount -t tmpfs tmpfs /dev/shm
# devtmpfs has no /dev/fd family; bash process substitution and many tools expect it.
ln -sf /proc/self/fd /dev/fd; ln -sf fd/0 /dev/stdin; ln -sf fd/1 /dev/stdout; ln -sf fd/2 /dev/stderr
hostname dropbench-vm 2>/dev/null
ip link set lo up || fail "ip link set lo up failed"
for dev in vcan0 vcan1; do
  ip link add dev "$dev" type vcan || fail "ip link add $dev type vcan failed"
  ip link set "$dev" up || fail "ip link set $dev up failed"
done
# Raw ttys: no \n -> \r\n translation on the caller's stdout/stderr.
for t in /dev/ttyS1 /dev/ttyS2; do stty -F "$t" 115200 raw -echo 2>/dev/null || fail "stty $t failed"; done

workdir=$(cat "$job/workdir")
cd "$workdir" || fail "cannot cd to $workdir"
# The caller's environment (export -p); sourced at top level so the declarations stay global.
source "$job/env.sh" || fail "cannot source the caller's environment"
[ -n "${TMPDIR:-}" ] && mkdir -p "$TMPDIR"
source "$job/cmd.sh" || fail "cannot read the command"
say "guest: running: ${CMD[*]}"
"${CMD[@]}" </dev/null >/dev/ttyS1 2>/dev/ttyS2
rc=$?
say "guest: command exited $rc"
finish "$rc"
