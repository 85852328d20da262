#!/usr/bin/env bash
# Every LeRobot export variant, loaded by the LeRobot releases that read it (not in CI: each
# release brings torch). Prints one OK/FAILED line per (release, variant).
#
#   scripts/check_lerobot_releases.sh GAZELINE VENV_0_3 VENV_0_4 VENV_0_7 [WORK]
#
# The venvs (Python 3.11 for 0.3.3 and 0.4.4, 3.12 for 0.7.1):
#   python3.11 -m venv V033 && V033/bin/pip install lerobot==0.3.3 pyarrow
#   python3.11 -m venv V044 && V044/bin/pip install lerobot==0.4.4 pyarrow
#   python3.12 -m venv V071 && V071/bin/pip install 'lerobot[dataset,viz]==0.7.1' pyarrow
set -euo pipefail
G=$1; V03=$2; V04=$3; V07=$4; W=${5:-/tmp/gazeline_lerobot_check}
here=$(cd "$(dirname "$0")" && pwd)
rm -rf "$W"; mkdir -p "$W"
"$G" synth --out "$W/sessions" --sessions 10 --seed 11 >/dev/null
"$G" ingest "$W/sessions" --out "$W/ds" >/dev/null
export HF_HUB_OFFLINE=1
status=0
run() { # venv name export-args...
  local venv=$1 name=$2; shift 2
  local out="$W/$name"
  /usr/bin/time -f "%e" -o "$W/$name.time" "$G" export "$W/ds" --out "$out" "$@" >/dev/null
  local size; size=$(du -sk "$out" | cut -f1)
  local backends=default
  case "$*" in *--video*) backends="torchcodec pyav" ;; esac
  for b in $backends; do
    local flag=(); [ "$b" != default ] && flag=(--video-backend "$b")
    if "$venv/bin/python" "$here/check_lerobot_export.py" --export "$out" --dataset "$W/ds" "${flag[@]}" > "$W/$name.$b.log" 2>&1; then
      echo "OK      $name [$b] ($("$venv/bin/python" -c 'import lerobot;print(lerobot.__version__)'), export $(cat "$W/$name.time") s, ${size} kB) $(grep -o 'PSNR (worst.*' "$W/$name.$b.log" || true)"
    else
      echo "FAILED  $name [$b]: see $W/$name.$b.log"; tail -5 "$W/$name.$b.log"; status=1
    fi
  done
}
run "$V03" v21_image          --format lerobot-v2.1
run "$V03" v21_video          --format lerobot-v2.1 --video
run "$V03" v21_video_avaloha  --format lerobot-v2.1 --video --gaze-names av-aloha
run "$V04" v3_04_image        --format lerobot-v3 --lerobot-version 0.4
run "$V04" v3_04_video        --format lerobot-v3 --lerobot-version 0.4 --video
run "$V07" v3_07_image        --format lerobot-v3
run "$V07" v3_07_video        --format lerobot-v3 --video
run "$V07" v3_07_video_avaloha --format lerobot-v3 --video --gaze-names av-aloha
run "$V07" v3_05_video        --format lerobot-v3 --lerobot-version 0.5 --video
# LeRobot's own Rerun viewer (needs `pip install 'lerobot[viz]'`) on one episode, saved to an
# .rrd. On an export without language columns: lerobot-dataset-viz 0.7.1 batches with torch's
# default collate, which refuses the null fields every language row has (`camera`,
# `tool_calls`), so it cannot open any dataset with language columns, LeRobot's own annotated
# ones included; lerobot-train uses its language-aware collate and is not affected.
if "$V07/bin/lerobot-dataset-viz" --repo-id gazeline/check --root "$W/v3_05_video" --episode-index 0 \
     --save 1 --output-dir "$W/viz" --num-workers 0 > "$W/viz.log" 2>&1 && ls "$W"/viz/*.rrd >/dev/null 2>&1; then
  echo "OK      lerobot-dataset-viz wrote $(ls "$W"/viz/*.rrd | head -1) ($(du -k "$W"/viz/*.rrd | head -1 | cut -f1) kB)"
else
  echo "FAILED  lerobot-dataset-viz: see $W/viz.log"; tail -5 "$W/viz.log"; status=1
fi
exit $status
