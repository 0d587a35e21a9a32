#!/usr/bin/env bash
# The V4L2 capture loop against a real kernel driver: boots Debian's kernel in a small virtual
# machine (qemu, emulated: about 25 s to boot) with the kernel's virtual camera driver, vivid,
# loaded, and runs there (1) examples/v4l2_probe in GREY and YUYV and (2) the daemon itself,
# `fisheye-mocap run --dry-run`, on a config whose camera is /dev/video0, checking from its
# status line that the camera's frames reach the pipeline.
#
# Needs (Debian): qemu-system-x86 busybox-static kmod cpio, and the kernel package, fetched here with
# apt-get download. Run from the repository: bash scripts/v4l2_vivid_test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
work=target/vivid
rm -rf "$work" && mkdir -p "$work/initrd"/{bin,modules,lib64,lib/x86_64-linux-gnu,proc,sys,dev,tmp}

# The same selection as .ci/run's release build; CI has built it already and says so with
# VIVID_PREBUILT=1 (then no cargo waits here for the build directory another build holds).
if [ -z "${VIVID_PREBUILT:-}" ]; then
    cargo build --release --workspace --bins --examples --features fisheye-mocap/v4l2
fi

pkg=$(apt-cache depends linux-image-amd64 | awk '/Depends: linux-image-/ {print $2; exit}')
(cd "$work" && apt-get download "$pkg" >/dev/null 2>&1 && dpkg-deb -x ./*.deb kernel)
kver=${pkg#linux-image-}
mods="$work/kernel/lib/modules/$kver/kernel/drivers/media"
for m in mc/mc.ko v4l2-core/videodev.ko v4l2-core/v4l2-dv-timings.ko common/v4l2-tpg/v4l2-tpg.ko \
    common/videobuf2/videobuf2-common.ko common/videobuf2/videobuf2-v4l2.ko \
    common/videobuf2/videobuf2-memops.ko common/videobuf2/videobuf2-vmalloc.ko \
    common/videobuf2/videobuf2-dma-contig.ko rc/rc-core.ko cec/core/cec.ko \
    test-drivers/vivid/vivid.ko; do
    cp "$mods/$m" "$work/initrd/modules/"
done

cp /bin/busybox "$work/initrd/bin/busybox"
for b in target/release/examples/v4l2_probe target/release/fisheye-mocap; do
    cp "$b" "$work/initrd/"
    for lib in $(ldd "$b" | awk '/=>/ {print $3} /ld-linux/ {print $1}'); do
        cp -L "$lib" "$work/initrd$lib" 2>/dev/null || cp -L "$lib" "$work/initrd/lib/x86_64-linux-gnu/"
    done
done

# One camera on /dev/video0 at 640x360 GREY (vivid's webcam input), another on the stream.
sed -e 's|^\[\[cameras\]\]$|[[cameras]]|' config/paper-lab.toml > "$work/initrd/cam.toml"
python3 - "$work/initrd/cam.toml" <<'PY'
import re, sys
p = sys.argv[1]
s = open(p).read()
i = s.index("[[cameras]]")
j = s.index("\n", s.index("name =", i))
s = s[:j] + '\ndevice = "/dev/video0"\npixel_format = "GREY"' + s[j:]
s = s.replace("width = 800                  # tracking resolution\nheight = 800", "width = 640\nheight = 360", 1)
s = re.sub(r'static_lights = \[[^\]]*\]', 'static_lights = []', s, count=1)
open(p, "w").write(s)
PY

cat > "$work/initrd/init" <<'SH'
#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc; mount -t sysfs sys /sys; mount -t devtmpfs dev /dev
for pass in 1 2 3 4; do for m in /modules/*.ko; do insmod "$m" 2>/dev/null; done; done
echo "devices: $(ls /dev/video* | tr '\n' ' ')"
/v4l2_probe /dev/video0 640 360 GREY
/v4l2_probe /dev/video0 640 360 YUYV
RUST_LOG=info timeout 5 /fisheye-mocap run --config /cam.toml --dry-run --status-every 1 > /tmp/run.log 2>&1
grep -m3 -E "capturing|cam1" /tmp/run.log
echo "END OF VM"
poweroff -f
SH
chmod +x "$work/initrd/init"
(cd "$work/initrd" && find . | cpio -o -H newc 2>/dev/null | gzip -1 > ../initrd.gz)

# Emulated, not KVM: nested KVM was seen to hang at boot here.
timeout 400 qemu-system-x86_64 -m 1024 -smp 2 -nographic -no-reboot \
    -kernel "$work/kernel/boot/vmlinuz-$kver" -initrd "$work/initrd.gz" \
    -append "console=ttyS0 quiet panic=-1" | tee "$work/console.log"

grep -q "END OF VM" "$work/console.log"
test "$(grep -c 'V4L2 PROBE OK' "$work/console.log")" -eq 2
grep -q "capturing 640x360 GREY" "$work/console.log"
grep -qE "cam1: [1-9][0-9.]* fps" "$work/console.log"
echo "vivid: V4L2 capture checked in GREY and YUYV, and the daemon captured from /dev/video0"
