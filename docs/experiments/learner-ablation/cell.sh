#!/bin/bash
# usage: cell.sh NAME SEED ITER [train flags...]
set -e
name=$1; seed=$2; it=$3; shift 3
d=/tmp/lrn/runs/$name/s$seed
if [ -f $d/eval.json ]; then exit 0; fi
rm -rf $d; mkdir -p $(dirname $d)
cd /work/wt/learner
t0=$(date +%s.%N)
nice -n 10 .venv/bin/curiosom train --fast --no-plots --no-progress --iterations $it --seed $seed --out $d --json "$@" > $d.train.json
t1=$(date +%s.%N)
nice -n 10 .venv/bin/curiosom evaluate $d --trials ${TRIALS:-10} --json > $d/eval.tmp
t2=$(date +%s.%N)
mv $d/eval.tmp $d/eval.json
echo "$name s$seed train $(echo "$t1-$t0"|bc) eval $(echo "$t2-$t1"|bc)" >> /tmp/lrn/times.log
