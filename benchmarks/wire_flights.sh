#!/bin/bash
# The gate mission with the shipped CNN over the wire backends, next to the in-process SITL, per seed:
# a real-time `serve` (the vehicle) and `gatenav fly` (the flight side) for crazyflie + AI-deck Wi-Fi
# (configs/crazyflie_wifi_sitl.yaml) and for MAVLink (configs/mavlink_sitl.yaml with the CNN on the
# serve side), 60 s airborne each, then `gatenav fly` in process; gates and collisions from the serve
# report (the ground truth the flight side cannot see). Run on a quiet machine: the wire flights are
# paced to the wall clock.
#
#   bash benchmarks/wire_flights.sh OUT_DIR 0 1 2        # -> OUT_DIR/summary.txt
out=$1; shift
cd "$(dirname "$0")/.."
mkdir -p $out
for S in "$@"; do
  for kind in wifi mavlink; do
    if [ $kind = wifi ]; then cfg=configs/crazyflie_wifi_sitl.yaml; extra=""; else cfg=configs/mavlink_sitl.yaml; extra="--set sitl.gap8.detector=cnn --set sitl.sensors.camera.render=true"; fi
    rm -f $out/ready_${kind}_$S
    python -m gatenav.sitl.serve --config $cfg --set seed=$S $extra --report $out/sitl_${kind}_$S.json --ready-file $out/ready_${kind}_$S > $out/serve_${kind}_$S.log 2>&1 &
    spid=$!
    for i in $(seq 100); do [ -s $out/ready_${kind}_$S ] && break; sleep 0.3; done
    python -m gatenav.cli fly -c $cfg --duration 60 --seed $S --out $out/fly_${kind}_$S > $out/fly_${kind}_$S.log 2>&1
    kill -TERM $spid; wait $spid
    python -c "import json;r=json.load(open('$out/sitl_${kind}_$S.json'));print('$kind seed $S gates',r['gates_passed'],'collisions',r['n_collisions'],'sim',r['sim_time_s'],'wall',r['wall_time_s'])" | tee -a $out/summary.txt
  done
  python -m gatenav.cli fly --duration 60 --seed $S --out $out/inproc_$S > $out/inproc_$S.log 2>&1
  python -c "
import json,glob
s=json.load(open(glob.glob('$out/inproc_$S/summary.json')[0]))
print('inproc seed $S gates',s.get('gates_passed', s.get('judge',{}).get('gates_passed')),'collisions',s.get('n_collisions', s.get('collisions')))" | tee -a $out/summary.txt
done
