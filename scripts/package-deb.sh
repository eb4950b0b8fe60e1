#!/usr/bin/env bash
# Builds the rtdrive Debian package from the output of `cargo build --release --bins`, and with
# --check verifies it the way CI does. docs/install.md is the operator's side of it.
#
#   cargo build --release --bins && scripts/package-deb.sh           # -> target/debian/*.deb
#   scripts/package-deb.sh --check                                   # build it, then verify it
#   scripts/package-deb.sh --check-only target/debian/rtdrive_*.deb  # verify a built package
#   scripts/package-deb.sh --check --bin-dir target/debug             # CI: the test build's binaries
#   scripts/package-deb.sh --systemd-test   # by hand: the units under a real systemd (see below)
#
# Why a script around dpkg-deb and not `cargo deb`: cargo-deb is not on a fresh machine, and
# `cargo install cargo-deb --locked` (3.8.0: 69 crates) took 1 min 58 s and 3 CPU-minutes (niced,
# beside other builds) on the 2-vCPU reference VM, ten times this whole step (about 13 s,
# --check included), for what is here a file copy; dpkg-deb is Debian's own tool and comes with
# dpkg on every Debian system.
# What cargo-deb would add (the binaries' shared-library dependencies, md5sums, conffiles, the
# systemd units) is done below with the Debian tools themselves: dpkg-shlibdeps (dpkg-dev)
# computes Depends, md5sum writes md5sums, and the maintainer scripts are the files in
# deploy/debian/, which do what this package needs and a generic generator does not: a random
# iceoryx2 prefix per installation (postinst). The staged tree is plain files, so `dpkg-deb -c`
# of the result is the whole truth about the package.
#
# The package (paths as installed):
#   /usr/bin/rtdrive, rtdrive-controller, rtdrive-plant    from $CARGO_TARGET_DIR/release (or
#                                                           --bin-dir), stripped
#   /usr/lib/systemd/system/rtdrive-controller@.service, rtdrive-plant@.service, rtdrive@.target
#   /usr/lib/sysusers.d/rtdrive.conf                        the system user rtdrive
#   /usr/lib/udev/rules.d/60-rtdrive.rules                  group rtdrive may hold cpu_dma_latency
#   /usr/share/rtdrive/service.toml                         config/service.toml with root_path
#                                                           /run/rtdrive/ and a prefix placeholder;
#                                                           postinst writes /etc/rtdrive/service.toml
#   /etc/rtdrive/scenarios/*.toml                           the scenario files of config/ (conffiles)
#   /usr/share/doc/rtdrive/                                 README.md, install.md, runtime.md,
#                                                           copyright, examples/robot-dynamixel.toml
#
# --check (CI's step, about 5 s after the 8 s build): `dpkg-deb -c` against the expected file list, owners and
# modes; `dpkg-deb -x` into a temporary root; `systemd-analyze verify` of the installed units
# (instance robot1), failing on any message about them; `sh -n` on the maintainer scripts; the
# installed service file, prefix filled in as postinst does, loaded by the packaged client. Then,
# where a private mount namespace with overlayfs is available (it is on the CI machines, which run
# as root), a real `dpkg -i` into overlays of /etc, /usr and /var, so nothing leaks onto the
# machine: the user, the generated service file (mode, owner, prefix), an upgrade that keeps the
# prefix, the daemons run for a second as user rtdrive with only CAP_SYS_NICE and CAP_IPC_LOCK
# (as the units give them; systemd is not PID 1 here, so the units themselves cannot be started),
# `rtdrive status` and `rtdrive stop` as rtdrive, and a purge. lintian runs when it is installed (it is optional: reported, never a failure).
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
target_dir="${CARGO_TARGET_DIR:-$repo/target}"
out_dir="$target_dir/debian"
bin_dir="$target_dir/release"
mode=build
deb=""

usage() { sed -n '2,8p' "$0" | sed 's/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
    case "$1" in
    --check) mode=check ;;
    --check-only) mode=check-only; deb="${2:?--check-only needs a .deb}"; shift ;;
    --in-namespace) mode=in-namespace ;;
    --systemd-test) mode=systemd-test ;;
    --systemd-inner) mode=systemd-inner ;;
    --out) out_dir="${2:?--out needs a directory}"; shift ;;
    --bin-dir) bin_dir="${2:?--bin-dir needs a directory}"; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "package-deb.sh: unknown argument '$1'" >&2; usage >&2; exit 2 ;;
    esac
    shift
done

if [ "$mode" = in-namespace ] || [ "$mode" = systemd-inner ]; then
    : "${WORK:?}" "${DEB:?}"
    deb=$DEB
else
    WORK=$(mktemp -d)
    trap 'rm -rf "$WORK"' EXIT
fi

die() { echo "package-deb.sh: error: $*" >&2; exit 1; }
need() { command -v "$1" >/dev/null || die "$1 not found ($2)"; }

BINS=(rtdrive rtdrive-controller rtdrive-plant)
UNITS=(rtdrive-controller@.service rtdrive-plant@.service rtdrive@.target)

# The scenario files of config/: every file with a top-level `law = ...` (the others there are
# service files).
scenario_files() {
    local f
    for f in "$repo"/config/*.toml; do
        if grep -q '^law *=' "$f"; then echo "$f"; fi
    done
}

build() {
    need dpkg-deb "Debian's dpkg"
    need dpkg-shlibdeps "Debian's dpkg-dev: apt-get install dpkg-dev"
    need cargo "the Rust toolchain, for the licence list of the linked crates"
    local b
    for b in "${BINS[@]}"; do
        [ -x "$bin_dir/$b" ] ||
            die "$bin_dir/$b is missing: run \`cargo build --release --bins\` first"
    done
    local version arch
    version=$(awk '/^\[workspace.package\]/{p=1; next} /^\[/{p=0} p && /^version *=/{gsub(/[" ]/, "", $0); sub(/version=/, ""); print; exit}' Cargo.toml)
    [ -n "$version" ] || die "no version in Cargo.toml [workspace.package]"
    local got
    got=$("$bin_dir/rtdrive" --version)
    [ "$got" = "rtdrive $version" ] ||
        die "$bin_dir/rtdrive says '$got', Cargo.toml says $version: rebuild"
    arch=$(dpkg --print-architecture)

    local work="$WORK/stage" root
    root="$work/debian/rtdrive"
    mkdir -p "$root/DEBIAN"

    for b in "${BINS[@]}"; do
        install -D -m 0755 "$bin_dir/$b" "$root/usr/bin/$b"
        if command -v strip >/dev/null; then
            strip --strip-unneeded "$root/usr/bin/$b"
        else
            echo "package-deb.sh: strip (binutils) not found: the binaries keep their symbols"
        fi
    done
    local u
    for u in "${UNITS[@]}"; do
        install -D -m 0644 "deploy/systemd/$u" "$root/usr/lib/systemd/system/$u"
    done
    install -D -m 0644 deploy/sysusers.d/rtdrive.conf "$root/usr/lib/sysusers.d/rtdrive.conf"
    install -D -m 0644 deploy/udev/60-rtdrive.rules "$root/usr/lib/udev/rules.d/60-rtdrive.rules"

    # The installed service file: config/service.toml (every key documented, the built-in
    # defaults) with the two [ipc] lines an installation changes. Each must match exactly once.
    local svc="$root/usr/share/rtdrive/service.toml"
    mkdir -p "$(dirname "$svc")"
    {
        echo "# /etc/rtdrive/service.toml: written once by the rtdrive package at its first install"
        echo "# from /usr/share/rtdrive/service.toml, with an iceoryx2 prefix of its own; upgrades never"
        echo "# touch it. Read by both units and by the client (rtdrive status --service this file)."
        echo "# Only [ipc] root_path, prefix and boot_prefix differ from the built-in defaults."
        echo "# docs/install.md."
        echo "#"
        sed -e 's|^root_path = "/tmp/rtdrive/"   # iceoryx2'"'"'s files (absolute, <= 48 bytes)$|root_path = "/run/rtdrive/"   # the units'"'"' RuntimeDirectory; iceoryx2'"'"'s files (absolute, <= 48 bytes)|' \
            -e 's|^prefix = "rtdrive_"           # prefix of every shared-memory object (<= 12 bytes)$|prefix = "@RTDRIVE_PREFIX@"    # drawn at install; used only with boot_prefix = false (<= 12 bytes)|' \
            -e 's|^boot_prefix = false           # true: draw|boot_prefix = true            # true: draw|' \
            config/service.toml
    } > "$svc"
    [ "$(grep -c '^root_path = "/run/rtdrive/"' "$svc")" = 1 ] &&
        [ "$(grep -c '^prefix = "@RTDRIVE_PREFIX@"' "$svc")" = 1 ] &&
        [ "$(grep -c '^boot_prefix = true ' "$svc")" = 1 ] ||
        die "config/service.toml: its [ipc] root_path/prefix/boot_prefix lines changed; update the sed in $0"
    chmod 0644 "$svc"

    local s conffiles=""
    while read -r s; do
        install -D -m 0644 "$s" "$root/etc/rtdrive/scenarios/$(basename "$s")"
        conffiles+="/etc/rtdrive/scenarios/$(basename "$s")"$'\n'
    done < <(scenario_files)
    [ -n "$conffiles" ] || die "no scenario files in config/"

    local doc="$root/usr/share/doc/rtdrive"
    install -D -m 0644 README.md "$doc/README.md"
    install -D -m 0644 docs/install.md "$doc/install.md"
    install -D -m 0644 docs/runtime.md "$doc/runtime.md"
    install -D -m 0644 config/robot-dynamixel.toml "$doc/examples/robot-dynamixel.toml"
    # copyright: the product's licence, the font built into the client, and every crate linked
    # into the three binaries with the licence its Cargo.toml declares.
    local crates
    crates=$(cargo tree --locked --offline -e normal -p rtdrive -p rtdrive-controller -p rtdrive-plant \
        --prefix none -f '{p}: {l}') || die "cargo tree failed (the licence list of the linked crates)"
    crates=$(grep -v '(proc-macro)' <<<"$crates" | sed 's/ (\*)//' | grep -v '^rtdrive' | sort -u)
    [ -n "$crates" ] || die "cargo tree listed no crates"
    {
        cat deploy/debian/copyright
        echo
        echo "Files: usr/bin/rtdrive (the DejaVu Sans font built into rtdrive-plot)"
        echo "Copyright: Bitstream, Inc.; Tavmjong Bah; DejaVu fonts team"
        echo "License: Bitstream-Vera and Arev-Fonts"
        sed -e 's/^[[:space:]]*$/./' -e 's/^/ /' crates/plot/fonts/LICENSE-DejaVu.txt
        echo
        echo "Files: usr/bin/*"
        echo "Comment: the binaries are statically linked with these crates (name version: licence"
        echo " declared in the crate's Cargo.toml):"
        sed 's/^/ /' <<<"$crates"
    } > "$doc/copyright"
    chmod 0644 "$doc/copyright"

    install -m 0755 deploy/debian/postinst deploy/debian/prerm deploy/debian/postrm "$root/DEBIAN/"
    printf '%s' "$conffiles" > "$root/DEBIAN/conffiles"

    local depends
    depends=$(cd "$work" && printf 'Source: rtdrive\n\nPackage: rtdrive\nArchitecture: any\n' > debian/control &&
        dpkg-shlibdeps -O "${BINS[@]/#/-edebian/rtdrive/usr/bin/}" | sed -n 's/^shlibs:Depends=//p')
    [ -n "$depends" ] || die "dpkg-shlibdeps found no dependencies"
    rm -f "$work/debian/control"

    local maintainer="${DEBFULLNAME:-} <${DEBEMAIL:-}>"
    if [ -z "${DEBFULLNAME:-}" ] || [ -z "${DEBEMAIL:-}" ]; then
        maintainer=$(git -C "$repo" log -1 --format='%an <%ae>' 2>/dev/null) ||
            die "set DEBFULLNAME and DEBEMAIL (the package's Maintainer)"
    fi
    local size
    size=$(du -sk --exclude=DEBIAN "$root" | cut -f1)
    cat > "$root/DEBIAN/control" <<EOF
Package: rtdrive
Version: $version
Architecture: $arch
Maintainer: $maintainer
Installed-Size: $size
Depends: $depends, adduser
Recommends: systemd, udev
Section: misc
Priority: optional
Homepage: https://github.com/rtdrive/rtdrive
Description: real-time adaptive control service for differential-drive robots
 rtdrive runs adaptive nonlinear controllers for unicycle robots (regulation to
 a pose while learning wheel radius, axle length, mass and inertia; tracking
 with bounded torques) as a hard-rate loop in one daemon and the robot (a
 simulator, or a bridge to DYNAMIXEL X-series wheel servos) in another, joined
 by iceoryx2 shared memory, with every deadline measured.
 .
 This package installs the controller and plant daemons as systemd template
 units run by the system user rtdrive with CAP_SYS_NICE and CAP_IPC_LOCK only,
 and the rtdrive client; see /usr/share/doc/rtdrive/install.md.
EOF
    (cd "$root" && find . -type f ! -path './DEBIAN/*' -printf '%P\0' | sort -z | xargs -0 md5sum) \
        > "$root/DEBIAN/md5sums"
    chmod 0644 "$root/DEBIAN/control" "$root/DEBIAN/conffiles" "$root/DEBIAN/md5sums"

    mkdir -p "$out_dir"
    deb="$out_dir/rtdrive_${version}_${arch}.deb"
    # gzip: every dpkg reads it, and it costs 4 s here against 20 s for dpkg-deb's default xz
    # (a 8.6 MB package instead of 3.9 MB).
    dpkg-deb --root-owner-group -Zgzip -z9 --build "$root" "$deb" >/dev/null
    echo "built $deb ($(du -h "$deb" | cut -f1), Depends: $depends, adduser)"
}

# The files the package must hold, one path a line, without the leading '/'.
expected_files() {
    local b u s
    for b in "${BINS[@]}"; do echo "usr/bin/$b"; done
    for u in "${UNITS[@]}"; do echo "usr/lib/systemd/system/$u"; done
    echo usr/lib/sysusers.d/rtdrive.conf
    echo usr/lib/udev/rules.d/60-rtdrive.rules
    echo usr/share/rtdrive/service.toml
    while read -r s; do echo "etc/rtdrive/scenarios/$(basename "$s")"; done < <(scenario_files)
    for s in README.md install.md runtime.md copyright examples/robot-dynamixel.toml; do
        echo "usr/share/doc/rtdrive/$s"
    done
}

check() {
    [ -f "$deb" ] || die "no package at $deb"
    command -v systemd-analyze >/dev/null ||
        die "systemd-analyze not found (Debian's systemd package): the units cannot be verified"
    local t0=$SECONDS fail=0
    echo "== checking $deb"

    # Contents: exactly the expected files, all root:root, binaries 0755, the rest 0644.
    local listing="$WORK/contents"
    dpkg-deb -c "$deb" > "$listing"
    awk '$1 !~ /^d/ {p=$6; sub(/^\.\//, "", p); print p}' "$listing" | sort > "$WORK/got"
    expected_files | sort > "$WORK/want"
    if ! diff -u "$WORK/want" "$WORK/got"; then
        echo "FAIL: the package's files differ from the expected list (- expected, + in the package)"
        fail=1
    fi
    local bad
    bad=$(awk '$2 != "root/root" {print}' "$listing")
    [ -z "$bad" ] || { echo "FAIL: not owned by root/root:"; echo "$bad"; fail=1; }
    bad=$(awk '$1 !~ /^d/ && (($6 ~ /^\.\/usr\/bin\// && $1 != "-rwxr-xr-x") || ($6 !~ /^\.\/usr\/bin\// && $1 != "-rw-r--r--")) {print}' "$listing")
    [ -z "$bad" ] || { echo "FAIL: unexpected modes:"; echo "$bad"; fail=1; }
    echo "contents: $(wc -l < "$WORK/got") files as expected, root:root, modes 0755/0644"

    # Control data: the conffiles are the scenario files; the maintainer scripts parse.
    local root="$WORK/root"
    mkdir -p "$root"
    dpkg-deb -x "$deb" "$root"
    dpkg-deb -e "$deb" "$WORK/control"
    if ! diff -u <(grep etc/rtdrive/scenarios "$WORK/want" | sed 's|^|/|') "$WORK/control/conffiles"; then
        echo "FAIL: DEBIAN/conffiles is not the list of scenario files"; fail=1
    fi
    local m
    for m in postinst prerm postrm; do
        sh -n "$WORK/control/$m" || { echo "FAIL: sh -n $m"; fail=1; }
    done
    echo "control: $(sed -n 's/^Depends: //p' "$WORK/control/control" | head -1) | conffiles ok | sh -n ok"

    # systemd-analyze verify with --root: the units as installed, ExecStart= checked against the
    # binaries in the extracted tree. The default dependencies (sysinit.target, ...) come from
    # this machine's systemd, copied beside them without overwriting. verify exits 0 on many
    # warnings (an unknown key, a bad value), so any line naming an rtdrive unit fails the check.
    cp -an /usr/lib/systemd/system/. "$root/usr/lib/systemd/system/" 2>/dev/null || true
    local verify_out
    verify_out=$(systemd-analyze verify --root="$root" \
        rtdrive-controller@robot1.service rtdrive-plant@robot1.service rtdrive@robot1.target 2>&1) ||
        { echo "FAIL: systemd-analyze verify exited $?"; fail=1; }
    if grep -qi rtdrive <<<"$verify_out"; then
        echo "FAIL: systemd-analyze verify:"; echo "$verify_out"; fail=1
    elif [ -n "$verify_out" ]; then
        echo "systemd-analyze verify: nothing about the rtdrive units; other output:"; echo "$verify_out"
    fi
    echo "systemd-analyze verify --root=<extracted> rtdrive-controller@robot1.service rtdrive-plant@robot1.service rtdrive@robot1.target: $( [ -z "$verify_out" ] && echo "no output" || echo "see above")"
    local u
    for u in rtdrive-controller@robot1.service rtdrive-plant@robot1.service; do
        echo "systemd-analyze security: $(systemd-analyze security --offline=yes --root="$root" "$u" 2>&1 | grep 'Overall exposure' | sed 's/^→ //')"
    done

    # The installed service file, with a prefix as postinst draws it, is what the daemons accept.
    sed 's/@RTDRIVE_PREFIX@/rt00000000_/' "$root/usr/share/rtdrive/service.toml" > "$WORK/service.toml"
    local rc=0 msg
    msg=$("$root/usr/bin/rtdrive" status --instance robot1 --service "$WORK/service.toml" \
        --service-set "ipc.root_path=\"$WORK/ipc/\"" 2>&1) || rc=$?
    if [ "$rc" != 1 ] || ! grep -q "no running instance" <<<"$msg"; then
        echo "FAIL: the installed service file: rtdrive status exited $rc: $msg"; fail=1
    else
        echo "service file: accepted by the packaged client (status: no running instance, exit 1)"
    fi

    install_test || fail=1

    if command -v lintian >/dev/null; then
        echo "lintian (informational):"
        lintian --no-tag-display-limit "$deb" 2>&1 | sed 's/^/  /' || true
    else
        echo "lintian: not installed (optional), not run"
    fi

    echo "== package check took $((SECONDS - t0)) s"
    [ "$fail" = 0 ] || die "the package check failed"
    echo "package check passed"
}

# dpkg -i / upgrade / run as rtdrive / purge, inside a private mount namespace whose /etc, /usr and
# /var are overlays and whose /run and /dev/shm are fresh tmpfs: nothing reaches the machine.
install_test() {
    if [ "$(id -u)" != 0 ]; then
        echo "install test: skipped (needs root for dpkg -i in a private mount namespace)"
        return 0
    fi
    if ! unshare -m --propagation private sh -c \
        "mkdir -p '$WORK/probe/u' '$WORK/probe/w' '$WORK/probe/m' && mount -t overlay overlay -o lowerdir=/etc,upperdir='$WORK/probe/u',workdir='$WORK/probe/w' '$WORK/probe/m'" 2>/dev/null; then
        echo "install test: skipped (no private mount namespace with overlayfs here)"
        return 0
    fi
    DEB="$deb" WORK="$WORK" unshare -m --propagation private bash "$repo/scripts/package-deb.sh" --in-namespace
}

# Inside a private mount namespace: /etc, /usr and /var as overlays whose changes go to
# $WORK/$1 (the machine's own stay untouched), /run and /dev/shm empty tmpfs.
private_system() {
    local d
    for d in etc usr var; do
        mkdir -p "$WORK/$1/$d/u" "$WORK/$1/$d/w"
        mount -t overlay overlay -o "lowerdir=/$d,upperdir=$WORK/$1/$d/u,workdir=$WORK/$1/$d/w" "/$d"
    done
    mount -t tmpfs -o mode=0755 tmpfs /run
    mount -t tmpfs -o mode=1777 tmpfs /dev/shm
}

# Runs inside the namespace (see install_test).
in_namespace() {
    set -euo pipefail
    private_system ov
    local fail=0
    t() { echo "install test: $*"; }
    bad() { echo "install test: FAIL: $*"; fail=1; }

    dpkg -i "$DEB" > "$WORK/dpkg-i.log" 2>&1 || { cat "$WORK/dpkg-i.log"; bad "dpkg -i"; return 1; }
    getent passwd rtdrive > /dev/null || bad "no user rtdrive"
    getent group rtdrive > /dev/null || bad "no group rtdrive"
    local conf=/etc/rtdrive/service.toml prefix
    [ "$(stat -c '%a %U:%G' "$conf")" = "640 root:rtdrive" ] || bad "$conf: $(stat -c '%a %U:%G' "$conf")"
    prefix=$(sed -n 's/^prefix = "\([^"]*\)".*/\1/p' "$conf")
    [[ "$prefix" =~ ^rt[0-9a-f]{8}_$ ]] || bad "prefix '$prefix'"
    grep -q '^root_path = "/run/rtdrive/"' "$conf" || bad "root_path in $conf"
    t "dpkg -i: user $(getent passwd rtdrive | cut -d: -f1,3,6,7), $conf 0640 root:rtdrive, prefix $prefix"

    # The units on the installed system, binaries where ExecStart= names them.
    local v
    v=$(systemd-analyze verify rtdrive-controller@robot1.service rtdrive-plant@robot1.service rtdrive@robot1.target 2>&1) || bad "systemd-analyze verify (installed) exited $?"
    if grep -qi rtdrive <<<"$v"; then bad "systemd-analyze verify (installed): $v"; else t "systemd-analyze verify of the installed units: ${v:-no output}"; fi

    dpkg -i "$DEB" > "$WORK/dpkg-i2.log" 2>&1 || { cat "$WORK/dpkg-i2.log"; bad "dpkg -i (upgrade)"; }
    [ "$(sed -n 's/^prefix = "\([^"]*\)".*/\1/p' "$conf")" = "$prefix" ] || bad "the upgrade changed the prefix"
    t "upgrade (dpkg -i again): prefix kept"

    # One instance, as the units run it: user rtdrive, group rtdrive (+ dialout for the plant),
    # ambient CAP_SYS_NICE + CAP_IPC_LOCK, nothing else in the bounding set, no new privileges,
    # the units' ExecStart= lines with %i = robot1, WorkingDirectory= the state directory.
    sed 's/^duration_s = .*/duration_s = 30/' /etc/rtdrive/scenarios/tracking-bounded-torque.toml > /etc/rtdrive/robot1.toml
    install -d -m 0750 -o rtdrive -g rtdrive /run/rtdrive /var/lib/rtdrive/robot1
    local caps="--inh-caps=-all,+sys_nice,+ipc_lock --ambient-caps=-all,+sys_nice,+ipc_lock --bounding-set=-all,+sys_nice,+ipc_lock --no-new-privs"
    exec_of() { sed -n 's/^ExecStart=//p' "/usr/lib/systemd/system/$1@.service" | sed 's/%i/robot1/g'; }
    (cd /var/lib/rtdrive/robot1 && umask 0027 &&
        exec setpriv --reuid=rtdrive --regid=rtdrive --clear-groups $caps $(exec_of rtdrive-controller)) \
        > "$WORK/controller.log" 2>&1 &
    NS_CPID=$!
    (cd /var/lib/rtdrive/robot1 && umask 0027 &&
        exec setpriv --reuid=rtdrive --regid=rtdrive --groups=dialout $caps $(exec_of rtdrive-plant)) \
        > "$WORK/plant.log" 2>&1 &
    NS_PPID=$!
    # Whatever happens below, the two daemons do not outlive the test.
    trap 'kill "$NS_CPID" "$NS_PPID" 2>/dev/null || true' EXIT
    local as_rtdrive="runuser -u rtdrive --" st="" i
    for i in $(seq 1 100); do
        if st=$($as_rtdrive rtdrive status --instance robot1 --service "$conf" 2>&1) && grep -q plant <<<"$st"; then break; fi
        sleep 0.1
    done
    grep -q plant <<<"$st" && t "rtdrive status as rtdrive: $(head -n 1 <<<"$st")" || bad "rtdrive status: $st"
    # Another user (root here) is refused, told whom to run as, and creates nothing.
    local other rc_other=0
    other=$(rtdrive status --instance robot1 --service "$conf" 2>&1) || rc_other=$?
    if [ "$rc_other" = 1 ] && grep -q "sudo -u rtdrive" <<<"$other"; then
        t "rtdrive status as root: exit 1: $(head -n 1 <<<"$other")"
    else
        bad "rtdrive status as root: exit $rc_other: $other"
    fi
    # The prefix of this boot, drawn by the first daemon into the runtime directory.
    local boot="" gm
    boot=$(cut -d' ' -f1 /run/rtdrive/shm-prefix 2>/dev/null || true)
    [[ "$boot" =~ ^rt[0-9a-f]{8}_$ ]] && [ "$boot" != "$prefix" ] || bad "boot prefix '$boot' (installation's $prefix)"
    [ "$(stat -c '%a %U' /run/rtdrive/shm-prefix)" = "640 rtdrive" ] || bad "/run/rtdrive/shm-prefix: $(stat -c '%a %U:%G' /run/rtdrive/shm-prefix)"
    t "boot prefix $boot in /run/rtdrive/shm-prefix ($(stat -c '%a %U:%G' /run/rtdrive/shm-prefix), /run/rtdrive $(stat -c '%a %U:%G' /run/rtdrive))"
    gm=$(ls /dev/shm | grep '_node\..*\.global_mgmt$' || true)
    [ -n "$gm" ] && t "/dev/shm: $(ls /dev/shm | wc -l) objects, all named ${boot}*: $( ls /dev/shm | grep -vc "^$boot" | sed 's/^0$/yes/')" || bad "no global management file in /dev/shm"
    [ -n "$gm" ] && t "iceoryx2's global management file: $(stat -c '%A %U:%G %n' "/dev/shm/$gm" | sed 's|/dev/shm/||')"
    [ -n "$gm" ] && [ "$(stat -c '%a' "/dev/shm/$gm")" = 600 ] || bad "the global management file is not 0600"
    $as_rtdrive rtdrive stop --instance robot1 --service "$conf" > "$WORK/stop.log" 2>&1 || bad "rtdrive stop: $(cat "$WORK/stop.log")"
    local crc=0 prc=0
    wait "$NS_CPID" || crc=$?
    wait "$NS_PPID" || prc=$?
    NS_CPID="" NS_PPID=""
    [ "$crc" = 0 ] && [ "$prc" = 0 ] || bad "exit codes: controller $crc, plant $prc"
    # The two capabilities must be enough, where root itself has them (CAP_SYS_NICE is bit 23,
    # CAP_IPC_LOCK bit 14 of CapEff).
    local eff need_rt=1
    eff=$(sed -n 's/^CapEff:[[:space:]]*//p' /proc/self/status)
    if (( (16#$eff & 0x804000) != 0x804000 )); then
        need_rt=0
        t "this machine gives root no CAP_SYS_NICE/CAP_IPC_LOCK (CapEff $eff): SCHED_FIFO and mlockall not required"
    fi
    local role
    for role in controller plant; do
        local log="$WORK/$role.log" line
        for line in sched_fifo lock_memory; do
            grep -q "rt: $line *applied" "$log" || [ "$need_rt" = 0 ] ||
                bad "$role as rtdrive: $line not applied: $(grep "rt: $line" "$log")"
        done
        t "$role as rtdrive: $(grep -o 'rt: sched_fifo *applied.*' "$log"); $(grep -o 'rt: lock_memory *applied: [^,]*' "$log" | sed 's/rt: //'); $(grep -o 'rt: cpu_dma_latency.*' "$log" | sed 's/rt: //')"
        [ -f "/var/lib/rtdrive/robot1/$role.json" ] || bad "no /var/lib/rtdrive/robot1/$role.json"
    done
    t "rtdrive stop as rtdrive: both daemons exited 0; reports: $(cd /var/lib/rtdrive/robot1 && stat -c '%n %a %U' controller.json plant.json | tr '\n' ' ')"

    dpkg --purge rtdrive > "$WORK/purge.log" 2>&1 || { cat "$WORK/purge.log"; bad "dpkg --purge"; }
    [ ! -e "$conf" ] && [ ! -e /var/lib/rtdrive ] && [ ! -e /usr/bin/rtdrive ] || bad "purge left files: $(ls -d "$conf" /var/lib/rtdrive /usr/bin/rtdrive 2>/dev/null)"
    [ -z "$(ls /dev/shm | grep -e "^$prefix" -e "^${boot:-$prefix}" || true)" ] || bad "purge left /dev/shm/$prefix* or /dev/shm/$boot*"
    t "purge: service file, /var/lib/rtdrive, /run/rtdrive and /dev/shm/$boot* removed; /etc/rtdrive/robot1.toml kept: $( [ -f /etc/rtdrive/robot1.toml ] && echo yes || echo no)"
    return "$fail"
}

# --systemd-test (by hand, not in CI): boots systemd as PID 1 of a private pid and mount namespace
# (overlays over /etc, /usr, /var; fresh /run, /dev/shm, /tmp), installs the package there and
# starts the real units. Test plumbing, the only change to the units: a drop-in with
# DefaultDependencies=no (this is no booted machine: sysinit.target and the rest are not
# started) and output to files. Units that would act on the machine (tmpfiles, sysctl, binfmt,
# remount, modules) are masked. It creates cgroups under /sys/fs/cgroup, and removes the ones
# it created when it ends.
systemd_test() {
    [ "$(id -u)" = 0 ] || die "--systemd-test needs root"
    [ -x /lib/systemd/systemd ] || die "no /lib/systemd/systemd"
    local before="$WORK/cgroups-before"
    find /sys/fs/cgroup -mindepth 2 -maxdepth 2 -type d | sort > "$before"
    mkdir -p "$WORK/sd"
    # The namespace has a /tmp of its own: the package goes where it can be seen.
    cp "$deb" "$WORK/sd/rtdrive.deb"
    deb="$WORK/sd/rtdrive.deb"
    DEB="$deb" WORK="$WORK" unshare --mount --pid --fork --mount-proc --propagation private \
        bash "$repo/scripts/package-deb.sh" --systemd-inner > "$WORK/sd/inner.log" 2>&1 &
    local ns_unshare=$! i
    SD_PID1="" SD_BEFORE="$before"
    # Whatever happens below, that systemd and its cgroups do not outlive the test.
    trap 'systemd_cleanup; rm -rf "$WORK"' EXIT
    for i in $(seq 1 100); do
        SD_PID1=$(pgrep -P "$ns_unshare" -x systemd 2>/dev/null || true)
        local pid1=$SD_PID1
        if [ -n "$pid1" ] && nsenter -t "$pid1" -m -p systemctl is-system-running >/dev/null 2>&1; then break; fi
        sleep 0.1
    done
    [ -n "$pid1" ] || { cat "$WORK/sd/inner.log"; die "systemd did not come up"; }
    local ns="nsenter -t $pid1 -m -p" fail=0
    t() { echo "systemd test: $*"; }
    bad() { echo "systemd test: FAIL: $*"; fail=1; }
    local logs="$WORK/sd"
    local st="$ns runuser -u rtdrive -- rtdrive status --instance robot1 --service /etc/rtdrive/service.toml"
    wait_status() {
        local k
        for k in $(seq 1 50); do
            if $st 2>/dev/null | grep -q "^plant:"; then return 0; fi
            sleep 0.1
        done
        return 1
    }

    $ns systemctl start rtdrive@robot1.target
    wait_status || bad "no status of robot1: $($st 2>&1)"
    t "$($st 2>&1 | head -n 1)"
    local ppid cpid
    ppid=$($ns systemctl show -p MainPID --value rtdrive-plant@robot1.service)
    t "plant credentials: $($ns grep -E '^(Uid|Groups|CapEff|CapBnd|CapAmb|NoNewPrivs|Seccomp):' "/proc/$ppid/status" | tr -s '\t ' ' ' | tr '\n' ';')"
    local role
    for role in controller plant; do
        local l="$logs/rtdrive-$role-robot1.log"
        grep -q 'rt: sched_fifo *applied' "$l" && grep -q 'rt: lock_memory *applied' "$l" ||
            bad "$role: $(grep 'rt: ' "$l")"
        t "$role: $(grep -o 'rt: sched_fifo.*' "$l" | head -n 1); $(grep -o 'rt: cpu_dma_latency.*' "$l" | head -n 1)"
    done

    # The controller killed under a running plant: the plant stays, control comes back.
    local k n0 gaps=""
    for k in 1 2 3; do
        n0=$(wc -l < "$logs/rtdrive-plant-robot1.log")
        cpid=$($ns systemctl show -p MainPID --value rtdrive-controller@robot1.service)
        $ns kill -9 "$cpid"
        sleep 2
        gaps+="$(tail -n +"$((n0 + 1))" "$logs/rtdrive-plant-robot1.log" | sed -n 's/.*commands are back after \([0-9]*\) zeroed.*/\1/p' | sort -n | tail -n 1) "
    done
    [ "$($ns systemctl show -p MainPID --value rtdrive-plant@robot1.service)" = "$ppid" ] ||
        bad "the plant was restarted with the controller"
    t "controller killed 3 times: restarted (NRestarts=$($ns systemctl show -p NRestarts --value rtdrive-controller@robot1.service)), plant pid unchanged, zero-torque periods until commands returned: $gaps"

    # Every start counts against systemd's start limit (5 in 10 s), the crashes' too: an operator
    # who restarts right after them resets it first.
    $ns systemctl reset-failed rtdrive-controller@robot1.service

    # What 60-rtdrive.rules does, emulated: a node of group rtdrive, mode 0660, over the device.
    $ns sh -c 'mknod /run/cdl c 10 259 && chgrp rtdrive /run/cdl && chmod 0660 /run/cdl && mount --bind /run/cdl /dev/cpu_dma_latency'
    $ns systemctl restart rtdrive@robot1.target
    wait_status || bad "no status after the restart"
    for role in controller plant; do
        grep 'rt: cpu_dma_latency' "$logs/rtdrive-$role-robot1.log" | tail -n 1 | grep -q applied ||
            bad "$role: cpu_dma_latency with the udev rule's permissions: $(grep 'rt: cpu_dma_latency' "$logs/rtdrive-$role-robot1.log" | tail -n 1)"
    done
    t "with /dev/cpu_dma_latency root:rtdrive 0660: $(grep -o 'rt: cpu_dma_latency.*' "$logs/rtdrive-controller-robot1.log" | tail -n 1)"

    $ns systemctl stop rtdrive-controller@robot1.service
    [ "$($ns systemctl is-active rtdrive-plant@robot1.service)" = active ] || bad "stopping the controller stopped the plant"
    t "systemctl stop rtdrive-controller@robot1: plant $($ns systemctl is-active rtdrive-plant@robot1.service)"
    $ns systemctl reset-failed rtdrive-controller@robot1.service
    $ns systemctl restart rtdrive@robot1.target
    wait_status || bad "no status after the restart"

    local up
    up=$($ns dpkg -i "$deb" 2>&1 | grep 'rtdrive:' || true)
    grep -q 'still running' <<<"$up" || bad "the upgrade did not name the running instance: $up"
    t "upgrade with the instance running: $(tr '\n' ' ' <<<"$up")"

    $ns runuser -u rtdrive -- rtdrive stop --instance robot1 --service /etc/rtdrive/service.toml > /dev/null 2>&1 || bad "rtdrive stop"
    sleep 0.5
    t "rtdrive stop: controller $($ns systemctl show -p ActiveState,Result --value rtdrive-controller@robot1.service | tr '\n' ' ')plant $($ns systemctl show -p ActiveState,Result --value rtdrive-plant@robot1.service | tr '\n' ' ')"

    $ns systemctl start rtdrive-controller@robot1.service rtdrive-plant@robot1.service
    wait_status || bad "no status before the purge"
    $ns dpkg --purge rtdrive > "$logs/purge.log" 2>&1 || bad "dpkg --purge: $(cat "$logs/purge.log")"
    local left
    left=$($ns systemctl list-units --no-legend --plain --state=active 'rtdrive*' | wc -l)
    [ "$left" = 0 ] || bad "rtdrive units still active after the purge: $($ns systemctl list-units --no-legend --plain --state=active 'rtdrive*' | tr '\n' ' ')"
    t "purge with the instance running: $left units active afterwards, /var/lib/rtdrive $($ns test -e /var/lib/rtdrive && echo kept || echo removed)"

    systemd_cleanup
    [ "$fail" = 0 ] || die "the systemd test failed"
    echo "systemd test passed"
}

# Ends --systemd-test's systemd (the pid namespace with it) and removes the cgroups it created.
systemd_cleanup() {
    [ -n "${SD_PID1:-}" ] || return 0
    kill -9 "$SD_PID1" 2>/dev/null || true
    SD_PID1=""
    wait 2>/dev/null || true
    local d
    comm -13 "$SD_BEFORE" <(find /sys/fs/cgroup -mindepth 2 -maxdepth 2 -type d | sort) |
        grep -E '\.(slice|scope|mount|service|socket|swap)$' | while read -r d; do
        find "$d" -depth -type d -exec rmdir {} \; 2>/dev/null || true
    done
}

# Inside --systemd-test's namespace: set up, install, exec systemd.
systemd_inner() {
    private_system sdov
    # A private /tmp that still shows $WORK (the package and the logs).
    mkdir -p /run/host-work && mount --bind "$WORK" /run/host-work
    mount -t tmpfs -o mode=1777 tmpfs /tmp
    mkdir -p "$WORK" && mount --bind /run/host-work "$WORK" && umount /run/host-work
    dpkg -i "$DEB"
    sed 's/^duration_s = .*/duration_s = 600/' /etc/rtdrive/scenarios/tracking-bounded-torque.toml > /etc/rtdrive/robot1.toml
    local u
    for u in rtdrive-controller@ rtdrive-plant@; do
        mkdir -p "/etc/systemd/system/$u.service.d"
        printf '[Unit]\nDefaultDependencies=no\n[Service]\nStandardOutput=append:%s/sd/%%p-%%i.log\nStandardError=inherit\n' \
            "$WORK" > "/etc/systemd/system/$u.service.d/test.conf"
    done
    mkdir -p /etc/systemd/system/rtdrive@.target.d
    printf '[Unit]\nDefaultDependencies=no\n' > /etc/systemd/system/rtdrive@.target.d/test.conf
    printf '[Unit]\nDescription=package test\nDefaultDependencies=no\n' > /etc/systemd/system/pkgtest.target
    for u in systemd-tmpfiles-setup.service systemd-tmpfiles-setup-dev.service systemd-tmpfiles-clean.service \
        systemd-sysctl.service systemd-binfmt.service systemd-remount-fs.service systemd-modules-load.service \
        systemd-random-seed.service; do
        ln -sf /dev/null "/etc/systemd/system/$u"
    done
    export container=rtdrive-test
    exec /lib/systemd/systemd --system --unit=pkgtest.target
}

case "$mode" in
build) build ;;
check) build; check ;;
check-only) check ;;
in-namespace) in_namespace ;;
systemd-test) build; systemd_test ;;
systemd-inner) systemd_inner ;;
esac
