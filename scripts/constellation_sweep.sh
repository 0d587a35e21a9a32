#!/usr/bin/env bash
# Where the LED constellation ends (issue 27): small-6dof's four LEDs scaled from the 250 mm
# class down to a Crazyflie's, each at the seed lab's 800 px and at 1600 px tracking resolution,
# open loop with the true lenses (what is swept is the geometry, not the calibration), and the
# coverage line and the pose errors of each run. Usage:
#   scripts/constellation_sweep.sh [DURATION_S] [OUT_DIR]
# It needs the release build (`cargo build --release --workspace`); six runs, a few minutes on
# two cores. The figures are in BENCHMARKS.md, "Where the method ends".
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-20}
out=${2:-runs/constellation-sweep}
bin=./target/release/fisheye-mocap-sitl
[ -x "$bin" ] || { echo "no $bin: run cargo build --release --workspace first" >&2; exit 1; }
mkdir -p "$out"
base=sitl/scenarios/small-6dof.toml
for scale in 1.0 0.7 0.43; do
    for res in 800 1600; do
        name="scale${scale}-px${res}"
        sc="$out/$name.toml"
        # The LEDs scaled (every coordinate of lights_frd_m), the tracking resolution set.
        python3 - "$base" "$sc" "$scale" "$res" <<'EOF'
import re, sys
src, dst, scale, res = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
text = open(src).read()
start = text.index("lights_frd_m = [")
end = text.index("]\n", text.index("\n]", start)) + 1
block = re.sub(r"-?\d+\.\d+", lambda m: f"{float(m.group()) * scale:.5f}", text[start:end])
text = text[:start] + block + text[end:]
text = re.sub(r"(?m)^resolution = \d+", f"resolution = {res}", text)
text = text.replace('name = "small-6dof"', f'name = "small-6dof x{scale} at {res} px"')
open(dst, "w").write(text)
EOF
        "$bin" run "$sc" --open-loop-only --true-intrinsics --quiet --duration "$duration" \
            --out "$out/$name" > "$out/$name.log" 2>&1 || { tail -5 "$out/$name.log"; exit 1; }
        echo "== $name"
        awk '/^## Pose error, whole flight/{w=1} w && /^\| (pose per frame|as sent)/' "$out/$name/summary.md"
        grep -E "^Coverage|^Position-only" "$out/$name/summary.md"
    done
done
