#!/usr/bin/env bash
# Run one command inside a throw-away qemu VM whose kernel has SocketCAN (vcan0, vcan1 up).
#
#   run-in-vm.sh [--setup] [--timeout SEC] [--keep-console FILE] [--virtual-time] [--] [CMD...]
#
# --setup             install the host tools (apt-get), fetch and cache the guest kernel and build the
#                     initramfs; idempotent: a second run downloads and rebuilds nothing.
# --timeout SEC       wall-clock limit for the VM (default 900); exit 124 when reached.
# --keep-console FILE copy the guest console (kernel + init messages) to FILE when the run fails.
# --virtual-time      while the guest computes, its clock counts instructions (qemu -icount
#                     shift=0,sleep=on: 1 ns each), so host load cannot stall it in its own time
#                     and it sees a steady CPU ~5x faster than wall-clock TCG; idle, the clock
#                     follows the host's (sleep=off would race ahead during 9p waits). CPU-bound
#                     work costs ~2x more wall time. For real-time processes inside the guest.
#
# The guest sees the host's root read-only (9p, tmpfs overlay: writes outside the work dir are
# thrown away), the current directory read-write at the same path, and the caller's environment.
# CMD's stdout/stderr come back on this script's stdout/stderr. Exit status: CMD's own; 124 wall-clock
# limit; 125 the VM itself failed (console kept); 2 bad usage or missing setup.
# Cache: $DROPBENCH_VM_CACHE, else $XDG_CACHE_HOME/dropbench-vm, else ~/.cache/dropbench-vm, else the
# repo's .cache/vm.
set -uo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)
prog="run-in-vm.sh"
err() { echo "$prog: $*" >&2; }
usage_err() { err "$*"; err "usage: $prog [--setup] [--timeout SEC] [--keep-console FILE] [--virtual-time] [--] [CMD...]"; exit 2; }

if [ -n "${DROPBENCH_VM_CACHE:-}" ]; then cache=$DROPBENCH_VM_CACHE
elif [ -n "${XDG_CACHE_HOME:-}" ]; then cache=$XDG_CACHE_HOME/dropbench-vm
elif [ -n "${HOME:-}" ] && [ "$HOME" != / ]; then cache=$HOME/.cache/dropbench-vm
else cache=$(cd "$here/../.." && pwd -P)/.cache/vm   # gitignored
fi
setup=0
timeout_s=900
keep_console=""
clock_args=()
mem_mb=${DROPBENCH_VM_MEM_MB:-1024}

while [ $# -gt 0 ]; do
  case "$1" in
    --setup) setup=1; shift ;;
    --timeout)
      [ $# -ge 2 ] || usage_err "--timeout needs a value in seconds"
      [[ "$2" =~ ^[0-9]+$ ]] && [ "$2" -gt 0 ] || usage_err "--timeout: '$2' is not a positive whole number of seconds"
      timeout_s=$2; shift 2 ;;
    --keep-console)
      [ $# -ge 2 ] && [ -n "$2" ] || usage_err "--keep-console needs a file name"
      keep_console=$2; shift 2 ;;
    --virtual-time) clock_args=(-icount shift=0,sleep=on); shift ;;
    --) shift; break ;;
    -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    -*) usage_err "unknown option '$1'" ;;
    *) break ;;
  esac
done
[ "$setup" = 1 ] || [ $# -gt 0 ] || usage_err "nothing to do: give --setup and/or a command"
[[ "$mem_mb" =~ ^[0-9]+$ ]] || usage_err "DROPBENCH_VM_MEM_MB: '$mem_mb' is not a whole number of MB"

# ---------------------------------------------------------------------------------------- setup
missing_packages() {
  local t pkgs=()
  for t in qemu-system-x86_64:qemu-system-x86 depmod:kmod candump:can-utils canplayer:can-utils ip:iproute2; do
    command -v "${t%%:*}" >/dev/null 2>&1 || pkgs+=("${t#*:}")
  done
  # The initramfs needs a static busybox (the dynamic one would need the host's libc in it).
  dpkg-query -W -f='${Status}' busybox-static 2>/dev/null | grep -q "install ok installed" || pkgs+=(busybox-static)
  printf '%s\n' "${pkgs[@]}" | sort -u | grep -v '^$'
}

install_tools() {
  local pkgs
  pkgs=$(missing_packages)
  [ -z "$pkgs" ] && return 0
  # shellcheck disable=SC2086
  if [ "$(id -u)" != 0 ]; then
    err "missing host packages: $(echo $pkgs); install them as root: apt-get install --no-install-recommends $(echo $pkgs)"
    return 1
  fi
  echo "$prog: installing $(echo $pkgs)"
  # shellcheck disable=SC2086
  if ! DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $pkgs >"$cache/apt.log" 2>&1; then
    # A fresh machine may have no package lists yet.
    DEBIAN_FRONTEND=noninteractive apt-get update -q >>"$cache/apt.log" 2>&1
    # shellcheck disable=SC2086
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $pkgs >>"$cache/apt.log" 2>&1 \
      || { err "apt-get install $(echo $pkgs) failed (log: $cache/apt.log)"; return 1; }
  fi
  pkgs=$(missing_packages)
  [ -z "$pkgs" ] || { err "still missing after apt-get: $(echo $pkgs)"; return 1; }
}

# The versioned kernel package the meta package depends on (changes with security updates).
resolve_kernel_pkg() {
  apt-cache depends linux-image-amd64 2>/dev/null \
    | awk '$1 == "Depends:" && $2 ~ /^linux-image-[0-9].*-amd64$/ { print $2; exit }'
}

fetch_kernel() {
  local pkg=$1 dir="$cache/kernel/$1" tmp
  [ -f "$dir/.complete" ] && return 0
  echo "$prog: fetching $pkg"
  tmp="$cache/kernel/.tmp-$pkg"
  rm -rf "$tmp" && mkdir -p "$tmp/root" || return 1
  # apt-get download drops privileges to _apt when it can write the folder; otherwise it warns.
  chmod 0777 "$tmp" 2>/dev/null
  (cd "$tmp" && apt-get download -q "$pkg" >"$tmp/download.log" 2>&1) \
    || { err "apt-get download $pkg failed (log: $tmp/download.log)"; return 1; }
  dpkg-deb -x "$tmp"/"$pkg"_*.deb "$tmp/root" || { err "dpkg-deb -x of $pkg failed"; return 1; }
  rm -f "$tmp"/*.deb
  local kver
  kver=$(ls "$tmp/root/lib/modules" | head -n1)
  [ -n "$kver" ] && [ -f "$tmp/root/boot/vmlinuz-$kver" ] || { err "$pkg has no /boot/vmlinuz or /lib/modules"; return 1; }
  depmod -b "$tmp/root" "$kver" || { err "depmod -b failed for $kver"; return 1; }
  echo "$kver" >"$tmp/kver"
  extract_vmlinux "$tmp/root/boot/vmlinuz-$kver" "$tmp/vmlinux" \
    || echo "$prog: note: no vmlinux extracted, booting the bzImage (about 4 s slower)"
  # Keep only the modules the guest loads (and modules.*): 470 MB -> a few MB. A changed module
  # list finds its modules missing and fetches again (do_setup).
  local moddir="$tmp/root/lib/modules/$kver" keepl m
  keepl=$(module_order "$moddir") || { err "cannot resolve guest modules in $pkg"; return 1; }
  mkdir -p "$tmp/keep" || return 1
  while read -r m; do
    mkdir -p "$tmp/keep/$(dirname "$m")" && mv "$moddir/$m" "$tmp/keep/$m" || return 1
  done <<<"$keepl"
  rm -rf "$moddir/kernel" "$tmp/root/usr" && mv "$tmp/keep/kernel" "$moddir/kernel" && rmdir "$tmp/keep" || return 1
  [ -f "$tmp/vmlinux" ] && rm -f "$tmp/root/boot/vmlinuz-$kver"
  rm -rf "$dir" && mv "$tmp" "$dir" && touch "$dir/.complete"
}

# vmlinux (ELF with a PVH entry note) out of the bzImage's xz payload: qemu boots it directly,
# skipping the real-mode setup and decompression, which are slow under TCG.
extract_vmlinux() {
  python3 - "$1" "$2" <<'PY'
import lzma, struct, sys
data = open(sys.argv[1], "rb").read()
off = data.find(b"\xfd7zXZ\x00")
if off < 0:
    sys.exit("no xz payload in the bzImage")
dec = lzma.LZMADecompressor(format=lzma.FORMAT_XZ)
out = dec.decompress(data[off:])
if out[:4] != b"\x7fELF":
    sys.exit("xz payload is not an ELF vmlinux")
# qemu needs the Xen ELF note XEN_ELFNOTE_PHYS32_ENTRY (type 18): the PVH entry point.
phoff, = struct.unpack_from("<Q", out, 0x20)
phentsize, phnum = struct.unpack_from("<HH", out, 0x36)
pvh = False
for i in range(phnum):
    p_type, _, p_offset, _, _, p_filesz = struct.unpack_from("<IIQQQQ", out, phoff + i * phentsize)
    if p_type != 4:  # PT_NOTE
        continue
    pos, end = p_offset, p_offset + p_filesz
    while pos + 12 <= end:
        namesz, descsz, ntype = struct.unpack_from("<III", out, pos)
        name = out[pos + 12:pos + 12 + namesz]
        pvh |= name == b"Xen\x00" and ntype == 18
        pos += 12 + (namesz + 3) // 4 * 4 + (descsz + 3) // 4 * 4
if not pvh:
    sys.exit("vmlinux has no PVH entry note")
open(sys.argv[2], "wb").write(out)
PY
}

# Modules the guest needs, expanded with their dependencies from modules.dep, each after its deps.
# sch_plug: the SocketCAN tier holds frames in a plugged qdisc to fill the tx queue (ENOBUFS).
guest_modules=(virtio_pci 9pnet_virtio 9p overlay vcan vxcan can-raw can-bcm can-gw can-isotp sch_plug)

module_order() {
  local moddir=$1
  python3 - "$moddir" "${guest_modules[@]}" <<'PY'
import os, sys
moddir, wanted = sys.argv[1], sys.argv[2:]
deps = {}
for line in open(os.path.join(moddir, "modules.dep")):
    mod, _, rest = line.partition(":")
    deps[mod.strip()] = rest.split()
byname = {os.path.basename(m).split(".ko")[0].replace("-", "_"): m for m in deps}
order, seen = [], set()
def visit(m):
    if m in seen:
        return
    seen.add(m)
    for d in reversed(deps[m]):   # modules.dep lists the deepest dependency last
        visit(d)
    order.append(m)
for w in wanted:
    key = w.replace("-", "_")
    if key not in byname:
        sys.exit(f"module {w} not in {moddir}/modules.dep (built in or missing)")
    visit(byname[key])
print("\n".join(order))
PY
}

build_initramfs() {
  local kdir=$1 kver moddir order key out stage
  kver=$(cat "$kdir/kver")
  moddir="$kdir/root/lib/modules/$kver"
  order=$(module_order "$moddir") || { err "cannot resolve guest modules"; return 1; }
  # Rebuilt when the init script, the kernel, the module set, busybox or this recipe changes.
  key=$( { cat "$here/init"; echo "$kver"; echo "$order"; sha256sum /bin/busybox; declare -f build_initramfs; } \
         | sha256sum | cut -c1-16)
  out="$cache/initramfs-$key.cpio"
  if [ ! -f "$out" ]; then
    echo "$prog: building initramfs for $kver"
    stage=$(mktemp -d "$cache/.initramfs.XXXXXX") || return 1
    mkdir -p "$stage"/{bin,dev,proc,sys,modules} || return 1
    cp /bin/busybox "$stage/bin/busybox" || { err "cannot copy /bin/busybox"; return 1; }
    local a
    # Relative links: busybox --install would point them at the staging path.
    for a in $(/bin/busybox --list); do [ "$a" = busybox ] || ln -s busybox "$stage/bin/$a"; done
    install -m 0755 "$here/init" "$stage/init"
    local m
    : >"$stage/modules.list"
    while read -r m; do
      cp "$moddir/$m" "$stage/modules/" 2>/dev/null || { err "module $m is not in the cache"; rm -rf "$stage"; return 1; }
      basename "$m" >>"$stage/modules.list"
    done <<<"$order"
    # Uncompressed: unpacking is cheap, decompression under TCG is not.
    (cd "$stage" && find . | LC_ALL=C sort | busybox cpio -o -H newc >"$out.tmp" 2>/dev/null) \
      || { err "cpio of the initramfs failed"; rm -rf "$stage"; return 1; }
    mv "$out.tmp" "$out"
    rm -rf "$stage"
  fi
  local kernel="$kdir/vmlinux"
  [ -f "$kernel" ] || kernel="$kdir/root/boot/vmlinuz-$kver"
  printf 'kernel=%s\ninitrd=%s\nkver=%s\n' "$kernel" "$out" "$kver" >"$cache/current.tmp" && mv "$cache/current.tmp" "$cache/current"
}

do_setup() {
  mkdir -p "$cache/kernel" || { err "cannot create cache dir $cache"; return 1; }
  install_tools || return 1
  local pkg
  pkg=$(resolve_kernel_pkg)
  if [ -z "$pkg" ]; then
    apt-get update -q >"$cache/apt.log" 2>&1
    pkg=$(resolve_kernel_pkg)
  fi
  [ -n "$pkg" ] || { err "cannot resolve the package linux-image-amd64 depends on (apt-cache depends; log: $cache/apt.log)"; return 1; }
  if [ ! -f "$cache/kernel/$pkg/.complete" ] && ! fetch_kernel "$pkg"; then
    # Stale package lists name a version the archive no longer has: refresh them, once.
    echo "$prog: refreshing the package lists and trying again"
    apt-get update -q >"$cache/apt.log" 2>&1
    pkg=$(resolve_kernel_pkg)
    [ -n "$pkg" ] && fetch_kernel "$pkg" || return 1
  fi
  if ! build_initramfs "$cache/kernel/$pkg"; then
    echo "$prog: fetching $pkg again (the cached copy lacks what the initramfs needs)"
    rm -f "$cache/kernel/$pkg/.complete"
    fetch_kernel "$pkg" && build_initramfs "$cache/kernel/$pkg" || return 1
  fi
  # Older kernels are of no further use.
  local d
  for d in "$cache/kernel"/*/; do
    [ "$(basename "$d")" = "$pkg" ] || rm -rf "$d"
  done
  find "$cache" -maxdepth 1 -name 'initramfs-*.cpio' ! -path "$(sed -n 's/^initrd=//p' "$cache/current")" -delete
  echo "$prog: ready ($pkg, cache $cache)"
}

if [ "$setup" = 1 ]; then
  do_setup || exit 2
fi
[ $# -gt 0 ] || exit 0

# ------------------------------------------------------------------------------------------ run
[ -f "$cache/current" ] || { err "the VM is not set up (no $cache/current): run $0 --setup"; exit 2; }
kernel=$(sed -n 's/^kernel=//p' "$cache/current")
initrd=$(sed -n 's/^initrd=//p' "$cache/current")
for f in "$kernel" "$initrd"; do
  [ -f "$f" ] || { err "missing $f: run $0 --setup"; exit 2; }
done
command -v qemu-system-x86_64 >/dev/null || { err "qemu-system-x86_64 not found: run $0 --setup"; exit 2; }

workdir=$(pwd -P)
job=$(mktemp -d "${TMPDIR:-/tmp}/dropbench-vm.XXXXXX") || { err "cannot create a job dir"; exit 2; }
trap 'rm -rf "$job"' EXIT
echo "$workdir" >"$job/workdir"
cp "$here/guest-run.sh" "$job/guest-run.sh"
# The caller's environment minus what belongs to this shell only.
export -p | grep -Ev '^declare -x (PWD|OLDPWD|SHLVL|_)=' >"$job/env.sh"
{ printf 'CMD=('; printf '%q ' "$@"; printf ')\n'; } >"$job/cmd.sh"
: >"$job/console.log"

# Guest console (ttyS0) to a file; ttyS1/ttyS2 are the caller's stdout/stderr. qemu gets the
# caller's own descriptors (an fd set: it dups them, so the file offset is shared and nothing the
# caller or this script writes before or after is overwritten), opened in append mode. qemu only
# takes write-only descriptors that way; a read-write one (a tty) is reopened by path, and one that
# cannot be reopened (a socket) gets a file in the job dir, copied out at the end.
serial_path() {   # $1 = fd (1 or 2); prints the chardev path
  local flags
  flags=$(awk '$1 == "flags:" { print $2 }' "/proc/$$/fdinfo/$1" 2>/dev/null)
  if [ -n "$flags" ] && [ $(( 8#$flags & 3 )) = 1 ]; then
    echo "/dev/fdset/$1"
  elif [ -f "/proc/$$/fd/$1" ] || [ -p "/proc/$$/fd/$1" ] || [ -c "/proc/$$/fd/$1" ]; then
    echo "/proc/$$/fd/$1"
  else
    : >"$job/out$1"; echo "$job/out$1"
  fi
}
out1=$(serial_path 1); out2=$(serial_path 2)
# qemu's option syntax: a comma inside a value is written twice (the work dir may hold one).
case "$job$cache" in *,*) err "the job or cache path has a comma: $job / $cache"; exit 2 ;; esac
start=$(date +%s.%N)
timeout --kill-after=10 "$timeout_s" qemu-system-x86_64 \
  -accel tcg -cpu max -smp 1 -machine pc "${clock_args[@]}" -m "$mem_mb" \
  -nodefaults -no-user-config -display none -nic none -no-reboot \
  -kernel "$kernel" -initrd "$initrd" \
  -append "console=ttyS0 quiet loglevel=4 panic=-1 8250.nr_uarts=3 tsc=reliable" \
  -chardev file,id=con,path="$job/console.log" -serial chardev:con \
  -chardev "file,id=out,path=$out1,append=on" -serial chardev:out \
  -chardev "file,id=err,path=$out2,append=on" -serial chardev:err \
  -virtfs local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap \
  -virtfs "local,path=${workdir//,/,,},mount_tag=work,security_model=none,multidevs=remap" \
  -virtfs "local,path=$job,mount_tag=job,security_model=none" \
  -add-fd fd=3,set=1 -add-fd fd=4,set=2 \
  </dev/null 3>&1 4>&2 >"$job/qemu.err" 2>&1
qrc=$?
[ "$out1" = "$job/out1" ] && cat "$job/out1"
[ "$out2" = "$job/out2" ] && cat "$job/out2" >&2
elapsed=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')

keep() {
  local dest=$keep_console
  [ -n "$dest" ] || dest="$cache/last-console.log"
  { cat "$job/console.log"; echo; if [ -s "$job/qemu.err" ]; then echo "--- qemu stderr"; cat "$job/qemu.err"; fi; } >"$dest" 2>/dev/null \
    && err "guest console kept in $dest"
}

if [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
  err "wall-clock limit of ${timeout_s}s reached (VM killed after ${elapsed}s)"
  keep; exit 124
fi
if [ ! -f "$job/status" ]; then
  err "the guest reported no exit status (qemu exit $qrc after ${elapsed}s)$( [ -s "$job/qemu.err" ] && echo ": $(head -n1 "$job/qemu.err")")"
  keep; exit 125
fi
rc=$(cat "$job/status")
[ -f "$job/guest-error" ] && err "$(cat "$job/guest-error")"
[[ "$rc" =~ ^[0-9]+$ ]] || { err "bad exit status '$rc' from the guest"; keep; exit 125; }
[ "$rc" = 0 ] || { [ -n "$keep_console" ] && keep; }
echo "$prog: guest command exited $rc after ${elapsed}s" >&2
exit "$rc"
