#!/bin/bash
# docs/own-camera.md's "Hours of video" table: peak resident memory and the time to the first
# step of `swindepth train --sequences` on 1920x1080 30 fps H.264 clips of MINUTES minutes
# (default 1 10 60), and the decode rate against ffmpeg's on the same file.
#
#   scripts/video_bench.sh [MINUTES...]      (WORK=/tmp/swindepth-video-bench, STEPS=20 by default)
#
# The clips: one minute of ffmpeg's testsrc2 pattern (libx264 veryfast: High profile, CABAC,
# B-frames, as cameras write), the longer ones that minute joined end to end without
# re-encoding. Every frame is kept (--static-threshold 0), the worst case for the cache.
# Rows: the paper's network at 192x352 (batch 1, the first step), the demo preset at its own
# size (batch 6), and the run opened alone (--steps 0: the frame source and the networks, no
# step); the longest clip gets the first row only. Then a training step's time with frames
# from the cache against frames in memory (--frames-in-memory), on the 1-minute clip, two
# interleaved rounds of STEPS steps each (the mean of steps 3 to STEPS). Peak memory is GNU time's maximum resident set size.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes=("${@:-1 10 60}")
read -r -a minutes <<<"${minutes[*]}"
work=${WORK:-/tmp/swindepth-video-bench}
STEPS=${STEPS:-20}
mkdir -p "$work"
cargo build --release --quiet
bin=$PWD/target/release/swindepth
one=$work/clip_1min.mp4
if [ ! -f "$one" ]; then
    ffmpeg -v error -y -f lavfi -i testsrc2=size=1920x1080:rate=30 -t 60 -c:v libx264 -preset veryfast \
        -pix_fmt yuv420p "$one.tmp.mp4"
    mv "$one.tmp.mp4" "$one"
fi
clip() { # the clip of $1 minutes in its own folder, printed
    local dir=$work/m$1
    mkdir -p "$dir"
    if [ ! -f "$dir/clip.mp4" ]; then
        if [ "$1" = 1 ]; then
            ln -sf "$one" "$dir/clip.mp4"
        else
            for _ in $(seq "$1"); do echo "file '$one'"; done >"$work/list_$1.txt"
            ffmpeg -v error -y -f concat -safe 0 -i "$work/list_$1.txt" -c copy "$dir/clip.tmp.mp4"
            mv "$dir/clip.tmp.mp4" "$dir/clip.mp4"
        fi
    fi
    echo "$dir"
}
run() { # minutes, label, train flags...: one table row
    local m=$1 label=$2
    shift 2
    local dir out
    dir=$(clip "$m")
    out=$work/run_${m}_${label// /_}
    rm -rf "$out"
    local log=$work/log_${m}_${label// /_}.txt
    /usr/bin/time -f "peak %M KB wall %e s" "$bin" train --sequences "$dir" --fov 80 --static-threshold 0 \
        --out "$out" --num-workers 1 "$@" >"$log" 2>&1
    local peak wall rate cache
    peak=$(grep -o 'peak [0-9]*' "$log" | awk '{printf "%.2f GB", $2 / 1e6}')
    wall=$(grep -o 'wall [0-9.]*' "$log" | awk '{print $2 " s"}')
    rate=$(grep -o '([0-9.]* frames/s)' "$log" | tr -d '()' || echo "-")
    cache=$(du -sh "$out/frame-cache" 2>/dev/null | cut -f1 || echo "-")
    echo "| $m min | $label | $peak | $wall | $rate | $cache |"
    rm -rf "$out"
}
echo "| footage | run | peak resident memory | time to the step (or the open) | decode rate | frame cache |"
echo "|---|---|---|---|---|---|"
for m in "${minutes[@]}"; do
    run "$m" "paper 192x352 b1, first step" --preset paper --height 192 --batch-size 1 --steps 1
    # The longest clip once (a decoding of an hour takes about 20 minutes here).
    if [ "$m" -le 10 ]; then
        run "$m" "paper 192x352, open alone" --preset paper --height 192 --batch-size 1 --steps 0
        run "$m" "demo preset, first step" --preset demo --steps 1
    fi
done
echo
echo "| run (1 min clip) | frames from | mean step (steps 3 to $STEPS), round 1 | round 2 (interleaved) |"
echo "|---|---|---|---|"
step_time() { # run folder: the mean step time over steps 3..end, from log.jsonl
    python3 - "$1/log.jsonl" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if '"kind":"train"' in l]
t = [r["seconds"] for r in rows]
d = [b - a for a, b in zip(t[2:], t[3:])]
print(f"{1000 * sum(d) / len(d):.0f} ms")
PY
}
dir=$(clip 1)
declare -A times
for round in 1 2; do
    for label in "demo preset|--preset demo" "paper 192x352 b2|--preset paper --height 192 --batch-size 2"; do
        read -r -a flags <<<"${label#*|}"
        for mode in cache memory; do
            extra=()
            [ "$mode" = memory ] && extra=(--frames-in-memory)
            out=$work/step_${mode}
            rm -rf "$out"
            "$bin" train --sequences "$dir" --fov 80 --static-threshold 0 --out "$out" --steps "$STEPS" \
                "${flags[@]}" "${extra[@]}" >/dev/null 2>&1
            times["${label%%|*}|$mode"]+=" $(step_time "$out") |"
            rm -rf "$out"
        done
    done
done
for key in "demo preset|cache" "demo preset|memory" "paper 192x352 b2|cache" "paper 192x352 b2|memory"; do
    echo "| ${key%%|*} | ${key#*|} |${times[$key]}"
done
echo
echo "| footage | ffmpeg -threads 1 | ffmpeg (its default threads) |"
echo "|---|---|---|"
for m in "${minutes[@]}"; do
    dir=$(clip "$m")
    frames=$((m * 1800))
    t1=$( { /usr/bin/time -f "%e" ffmpeg -v error -threads 1 -i "$dir/clip.mp4" -f null - ; } 2>&1 | tail -1)
    tn=$( { /usr/bin/time -f "%e" ffmpeg -v error -i "$dir/clip.mp4" -f null - ; } 2>&1 | tail -1)
    echo "| $m min | $(awk -v n=$frames -v t="$t1" 'BEGIN{printf "%.0f frames/s", n / t}') |" \
        "$(awk -v n=$frames -v t="$tn" 'BEGIN{printf "%.0f frames/s", n / t}') |"
done
