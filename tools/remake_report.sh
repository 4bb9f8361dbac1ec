#!/usr/bin/env bash
# Re-make docs/report from the committed policies: every results folder it reads (each an
# `uprise eval` of a policy under policies/), then `uprise report` of those folders and the
# policies' training logs. Folders already under results/ are kept, so an interrupted run
# goes on where it stopped; the report is written to a scratch folder first and replaces
# docs/report only when it is complete.
# Usage: tools/remake_report.sh [OUT]   (from anywhere; OUT defaults to docs/report)
# UPRISE names the binary (default: target/release/uprise, built if missing).
# Its evaluations and report took 47 minutes on one core of a 2-core host, beside other work.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-docs/report}
uprise=${UPRISE:-target/release/uprise}
[ -x "$uprise" ] || cargo build --release
mkdir -p results

results=()  # the report's results folders, in its order
ev() {  # ev FOLDER EVAL-ARGS...
  local dir=results/$1
  shift
  results+=("$dir")
  [ -f "$dir/metrics.json" ] && return 0
  rm -rf "$dir"
  echo "eval $dir"
  "$uprise" eval "$@" --out "$dir" | tail -n 1
}

ev go2w-ed-flat --policy policies/go2w-default --episodes 2048
ev go2w-baseline-flat --policy policies/go2w-baseline-1000 --episodes 2048
for p in go2w-fixed-s22 go2w-baseline-fixed-s24 go2w-driven-s24-seed3 go2w-fixed-s24-seed3 \
  go2w-baseline-driven-s24-seed3 go2w-baseline-fixed-s24-seed3 go2w-seed2-20min go2w-seed3-s41 \
  go2w-fixed-s23-seed2; do
  ev "$p-flat" --policy "policies/$p" --episodes 2048
done
ev go2w-ed-mixed --policy policies/go2w-default --episodes 500 --terrain mixed
ev go2w-baseline-mixed --policy policies/go2w-baseline-1000 --episodes 500 --terrain mixed
ev go2w-ed-pushes --policy policies/go2w-default --episodes 256 --pushes 3 --push-speed 1.0 --push-interval 2
kyon=(kyon-ed-default kyon-ed-std05 kyon-ed-seed2-smooth2 kyon-ed-std05-smooth2 kyon-ed-std05-seed3-smooth2)
for p in "${kyon[@]}" kyon-ed-seed2 kyon-ed-std05-seed3 kyon-baseline kyon-baseline-fixed-s23; do
  ev "$p-flat" --policy "policies/$p" --episodes 2048
done
for p in "${kyon[@]}" kyon-baseline; do
  ev "$p-mixed" --policy "policies/$p" --episodes 500 --terrain mixed
done
# The policies on DC motors: Go2-W's on the DC settings, KYON's ideal-motor baseline on KYON's.
ev go2w-ed-dc --policy policies/go2w-default --robot assets/robots/dc/go2w.toml --episodes 2048
ev go2w-baseline-dc --policy policies/go2w-baseline-1000 --robot assets/robots/dc/go2w.toml --episodes 2048
ev kyon-baseline-dc --policy policies/kyon-baseline --robot policies/kyon-dc/kyon.toml --episodes 2048
ev kyon-dc-flat --policy policies/kyon-dc --episodes 2048
ev kyon-dc-mixed --policy policies/kyon-dc --episodes 500 --terrain mixed

runs=(
  go2w-default go2w-fixed-s22 go2w-baseline-fixed-s24 go2w-driven-s24-seed3 go2w-fixed-s24-seed3
  go2w-baseline-driven-s24-seed3 go2w-baseline-fixed-s24-seed3 go2w-seed2-20min go2w-seed3-s41
  go2w-fixed-s23-seed2 kyon-ed-default kyon-ed-std05 kyon-ed-seed2-smooth2 kyon-ed-std05-smooth2
  kyon-ed-std05-seed3-smooth2 kyon-ed-seed2 kyon-ed-std05-seed3 kyon-baseline
  kyon-baseline-fixed-s23 kyon-dc
)
scratch=$(mktemp -d)
"$uprise" report "${results[@]}" "${runs[@]/#/policies/}" --out "$scratch/report"
rm -rf "$out"
mv "$scratch/report" "$out"
rmdir "$scratch"
echo "report: $out/report.md"
