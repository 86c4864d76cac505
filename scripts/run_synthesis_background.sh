#!/bin/sh
# The long synthesis jobs, in order, each resumable: the N = 40 reproduction (Algorithms 1-3),
# then the benchmark, then the tables and figures from the cached results.
# Usage: nohup sh scripts/run_synthesis_background.sh > docs/data/background.log 2>&1 &
cd "$(dirname "$0")/.." || exit 2
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1
while pgrep -f "scripts/reproduce_paper.py --n 40" > /dev/null; do sleep 30; done
nice -n 10 .venv/bin/python scripts/reproduce_paper.py --n 40 --methods alg1,alg2,alg3 >> docs/data/reproduction/run_n40.log 2>&1
nice -n 10 .venv/bin/python scripts/bench_synthesis.py --cases pstep_riccati,kstep,pstep_sdp,alg1,alg2,alg3,init --threads 1
OPENBLAS_NUM_THREADS=2 OMP_NUM_THREADS=2 nice -n 10 .venv/bin/python scripts/bench_synthesis.py --cases pstep_riccati,kstep --ns 10,20,40 --threads 2
.venv/bin/python scripts/bench_synthesis.py --report-only
.venv/bin/python scripts/reproduce_paper.py --n 40 --methods alg1,alg2,alg3,nonsmooth,sampled,default
