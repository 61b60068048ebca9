#!/usr/bin/env bash
# A fixed session of user commands whose every output file must stay bit for bit
# the same across a refactor. Run it once with the old code and once with the new
# (each with its own `taichi-school` first on PATH), into two empty folders, then
# compare the two trees:
#
#   PATH=/work/venv-old/bin:$PATH bash .ci/identity/user_session.sh /work/identity/old
#   PATH=/work/venv/bin:$PATH bash .ci/identity/user_session.sh /work/identity/new
#   /work/venv-old/bin/python .ci/identity/compare.py /work/identity/old /work/identity/new
#
# (compare.py needs numpy, h5py, gsd, imageio with imageio-ffmpeg, pyyaml and pyarrow:
# any venv with the project's plot and parquet extras.)
#
# OUTDIR is also the scratch folder the commands run in, and every path given to
# them is relative to it, so the two trees differ only in their root. Each
# command's stdout and stderr go to OUTDIR/logs/NN-name.{out,err}, its exit code
# to OUTDIR/logs/NN-name.rc. Small systems, fixed seeds, one thread where a
# command takes a thread count (results do not depend on it, but the recorded
# settings do). A few minutes on two cores.
set -euo pipefail

if [ $# -ne 1 ]; then
    echo "usage: $0 OUTDIR   (an empty or new folder)" >&2
    exit 2
fi
out=$1
mkdir -p "$out"
if [ -n "$(ls -A "$out")" ]; then
    echo "$0: $out is not empty" >&2
    exit 2
fi
out=$(cd "$out" && pwd)
cd "$out"
mkdir logs

# matplotlib's PDF writer stamps the creation date unless this is set.
export SOURCE_DATE_EPOCH=0
# No terminal: progress as log lines; one locale for any formatting.
export LC_ALL=C.UTF-8 TZ=UTC PYTHONHASHSEED=0

echo "taichi-school: $(command -v taichi-school)"
echo "python: $(python -c 'import sys, taichi_school; print(sys.executable, taichi_school.__file__)')"

n=0
# step NAME EXPECTED_RC CMD...: run CMD, log it, stop unless its exit code is EXPECTED_RC.
step() {
    local name=$1 want=$2
    shift 2
    n=$((n + 1))
    local tag
    tag=$(printf '%02d-%s' "$n" "$name")
    printf '+ [%s]' "$tag"
    printf ' %q' "$@"
    printf '\n'
    local t0=$SECONDS rc=0
    "$@" >"logs/$tag.out" 2>"logs/$tag.err" </dev/null || rc=$?
    echo "$rc" >"logs/$tag.rc"
    echo "  exit $rc, $((SECONDS - t0)) s"
    if [ "$rc" != "$want" ]; then
        echo "$0: [$tag] exited $rc, expected $want; its stderr:" >&2
        tail -n 20 "logs/$tag.err" >&2
        exit 1
    fi
}

T1=(--set backend.threads=1)

# 1. The README's quickstart, exactly as a new user types it (Taichi's thread count).
step quickstart 0 taichi-school run quickstart

# 2. A 2-replica run: per-replica zeta, online analysis (MSD, density, swirl),
#    a movie for every replica and a snapshot at t = 5.
two=renders/two
step two-replicas 0 taichi-school run quickstart --out "$two" "${T1[@]}" \
    --set name=two --set model.N=120 --set box.L='[12, 12, 12]' --set initial.radius=3.0 \
    --set ensemble.replicas=2 --set ensemble.seed=7 --set 'model.zeta=[0.1, 1.0]' \
    --set integrator.t_end=12 --set output.observe_every=0.25 --set output.trajectory_every=1 \
    --set analysis.start=2 --set analysis.msd_every=0.1 --set analysis.density_every=1 \
    --set analysis.swirl_every=0.5 --set analysis.density_bins=20 \
    --set render.every=0.5 --set render.size='[320, 180]' --set render.replicas=all \
    --set 'render.snapshot_times=[5]'

# 3. A one-replica run of N_u = 1 (a second run for figure/analyze, different physics).
one=renders/one
step one-replica 0 taichi-school run quickstart --out "$one" "${T1[@]}" \
    --set name=one --set model.N=100 --set model.N_u=1 --set box.L='[12, 12, 12]' \
    --set initial.radius=3.0 --set ensemble.seed=3 --set integrator.t_end=8 \
    --set output.observe_every=0.5 --set output.trajectory_every=1 --set render.every=null

# 4. Analysis of every run folder under renders/, and of two runs with a window and groups.
step analyze-all 0 taichi-school analyze renders/ --window 4 8 --out tables/all
step analyze-groups 0 taichi-school analyze "$two" "$one" --window 6 12 --fit-range 0.2 2 \
    --group-by N_u,zeta --out tables/groups
step analyze-trajectory 0 taichi-school analyze "$two" --window 6 12 --fit-range 1 4 \
    --msd-source trajectory --group-by none --out tables/two-trajectory

# 5. Re-render from the trajectory with another camera, a still from the checkpoint.
step render-top 0 taichi-school render "$two" --camera top --size 320x180 --replica all \
    --times 3 --out rendered/top --threads 1
step render-state 0 taichi-school render "$two" --state "$two/checkpoint.npz" \
    --camera azimuth=30,elevation=10 --size 256x144 --out rendered/state --threads 1
step render-one 0 taichi-school render "$one" --every 4 --size 240x136 --supersample 1 \
    --fps 10 --quality 5 --threads 1

# 6. A panel figure of the final snapshots.
step figure 0 taichi-school figure snapshots "$two" "$one" -o figures/snapshots.png \
    --panel-size 240x180 --threads 1
step figure-replica 0 taichi-school figure snapshots "$two" --replica 1 --scale per-panel \
    --no-legend --title "zeta = 1" -o figures/replica1.png --panel-size 200x150 --threads 1

# 7. Every plot type.
for fig in pm order-size density msd axis; do
    step "plot-$fig" 0 taichi-school plot "$two" "$one" --figure "$fig" --window 6 12 \
        --fit-range 0.2 2 --dpi 60 -o "plots/$fig"
done

# 8. Tidy tables.
step export-csv 0 taichi-school export "$two" -o exports/two.csv
step export-parquet 0 taichi-school export "$one" --format parquet -o exports/one.parquet

# 9. A small sweep (2 state points x 2 samples, one sample a job), run twice (the
#    second finds everything completed), its status, analysis and export.
cat >sweep-tiny.yaml <<'EOF'
name: tiny
base: quickstart
set:
  model.N: 60
  box.L: [10, 10, 10]
  initial.radius: 2.5
  integrator.t_end: 4
  output.observe_every: 0.5
  output.trajectory_every: 2
  render.every: null
grid:
  zeta: [0.1, 1.0]
samples: 2
replicas_per_job: 1
seed: 11
local:
  jobs: 1
EOF
step sweep-dry 0 taichi-school sweep sweep-tiny.yaml --dry-run --rate 1e6
step sweep 0 taichi-school sweep sweep-tiny.yaml --jobs 1 --progress log
step sweep-again 0 taichi-school sweep sweep-tiny.yaml --jobs 1 --progress log
step status 0 taichi-school status renders/sweeps/tiny
step analyze-sweep 0 taichi-school analyze renders/sweeps/tiny --window 2 4 --out tables/sweep
step export-sweep 0 taichi-school export renders/sweeps/tiny -o exports/sweep.csv

# 10. The paper's Fig. 3 at smoke scale (its runs are Fig. 2's smoke sweep).
step reproduce-fig3 0 taichi-school reproduce fig3 --scale smoke --out reproduce/fig3 \
    --jobs 1 --progress log

# 11. Errors a user meets: a bad --set, an existing run without --force.
step bad-set 2 taichi-school run quickstart --set model.N_u=0 --out renders/bad
step exists 2 taichi-school run quickstart --out "$one" "${T1[@]}" \
    --set name=one --set model.N=100 --set model.N_u=1 --set box.L='[12, 12, 12]' \
    --set initial.radius=3.0 --set ensemble.seed=3 --set integrator.t_end=8 \
    --set output.observe_every=0.5 --set output.trajectory_every=1 --set render.every=null

# 12. Extend the completed one-replica run to t = 10 (its files grow, bit for bit as
#     one run to 10), and list the shipped configs.
step extend 0 taichi-school run "$one" "${T1[@]}" --set integrator.t_end=10
step configs 0 taichi-school configs

echo "done: $n commands in $SECONDS s, outputs in $out"
