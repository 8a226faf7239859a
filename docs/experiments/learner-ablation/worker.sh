#!/bin/bash
# pops "NAME SEED ITER TRIALS flags..." lines from /tmp/lrn/queue.txt until empty
while true; do
  line=$(flock /tmp/lrn/queue.lock bash -c 'l=$(head -1 /tmp/lrn/queue.txt); [ -n "$l" ] && sed -i 1d /tmp/lrn/queue.txt; echo "$l"')
  [ -z "$line" ] && break
  [ -f /tmp/lrn/stop ] && break
  set -- $line
  name=$1; seed=$2; it=$3; trials=$4; shift 4
  TRIALS=$trials /tmp/lrn/cell.sh $name $seed $it "$@" >> /tmp/lrn/worker.$$.log 2>&1 || echo "FAIL $line" >> /tmp/lrn/fail.log
done
