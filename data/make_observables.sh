#!/usr/bin/env bash
# Synthetic lab observables of one forward run at known friction: PTV depth profiles,
# tracer paths by the sidewall and the front, in the formats `calibrate` reads.
#
#   data/make_observables.sh ANGLE PACKING STATIONS PREFIX [--scene FILE]
#
# runs `simulate` at TRUTH (default 0.25,0.2,0.1) to 0.45 s with frames, then writes
#   PREFIX_profiles.csv  t,x,y,u   profiles at the STATIONS (m, comma-separated) at t = 0.1, 0.2,
#                                  0.3 s, or at the times of PROFILE_TIMES (s, comma-separated, to 0.44)
#   PREFIX_tracers.csv   id,t,x,y  9 tracers: the wall spheres nearest to a 3 x 3 grid over the
#                                  packing's side view (20, 50, 80 % of its length and height),
#                                  their positions every 0.05 s to 0.4 s
#   PREFIX_front.csv     t,x_front every 0.02 s to 0.4 s
#   PREFIX_area.csv      t,area_ratio every 0.01 s to 0.4 s (or every 0.02 s to AREA_END s, when
#                                  AREA_END is set), from the same run
set -euo pipefail
B=${FLUMECAL:-target/release/flumecal}
TRUTH=${TRUTH:-0.25,0.2,0.1}
PROFILE_TIMES=${PROFILE_TIMES:-0.1,0.2,0.3}
AREA_END=${AREA_END:-}
UNTIL=0.45
[ -n "$AREA_END" ] && UNTIL=$(awk -v a="$AREA_END" 'BEGIN { print (a > 0.45 ? a : 0.45) }')
angle=$1 packing=$2 stations=$3 prefix=$4
shift 4
run=$(mktemp -d)
trap 'rm -rf "$run"' EXIT
$B simulate "$@" --angle "$angle" --packing "$packing" --friction "$TRUTH" --until "$UNTIL" --ptv-times "$PROFILE_TIMES" \
  --no-early-stop --quiet --force --out "$run/run" > /dev/null
# profiles: (t, x, y, u) of every box of the simulated profiles
$B profiles --run "$run/run" --x "$stations" --t "$PROFILE_TIMES" --out "$run/profiles" > /dev/null
awk -F, 'NR==1{print "t,x,y,u"; next} {printf "%s,%s,%.5f,%.5f\n", $1, $2, $3, $4}' \
  "$run/profiles/profiles.csv" > "${prefix}_profiles.csv"
# tracers: starts on a grid over the side view of the spheres by the wall at t = 0
awk -F, 'NR>1 && $4 <= $5 { if ($2 > X) X = $2; if ($3 > Y) Y = $3 }
  END { print "id,t,x,y"; n = 0
        for (i = 2; i <= 8; i += 3) for (j = 2; j <= 8; j += 3) printf "%d,0,%.4f,%.4f\n", n++, X * i / 10, Y * j / 10 }' \
  "$run/run/frames/frame_t0000000000us.csv" > "$run/starts.csv"
$B trajectories --run "$run/run" --tracers "$run/starts.csv" --until 0.4 --out "$run/traj" > /dev/null
# keep t = 0 and every 0.05 s of each simulated path
awk -F, 'NR==1{print "id,t,x,y"; next} { k = $3 / 0.05; if (k - int(k + 0.5) < 1e-6 && int(k + 0.5) - k < 1e-6) printf "%s,%s,%.5f,%.5f\n", $1, $3, $4, $5 }' \
  "$run/traj/trajectories.csv" > "${prefix}_tracers.csv"
# front: area.csv's x_front every 4th sample (20 ms) to 0.4 s
awk -F, 'NR==1{print "t,x_front"; next} (NR-2)%4==0 && $1 <= 0.4 + 1e-9 {printf "%s,%.5f\n", $1, $5}' \
  "$run/run/area.csv" > "${prefix}_front.csv"
if [ -n "$AREA_END" ]; then
  awk -F, -v end="$AREA_END" 'NR==1{print "t,area_ratio"; next} (NR-2)%4==0 && $1 <= end + 1e-9 {printf "%.4f,%s\n", $1, $2}' \
    "$run/run/area.csv" > "${prefix}_area.csv"
else
  awk -F, 'NR==1{print "t,area_ratio"; next} (NR-2)%2==0 && $1 <= 0.4 + 1e-9 {print $1","$2}' \
    "$run/run/area.csv" > "${prefix}_area.csv"
fi
echo "wrote ${prefix}_area.csv ${prefix}_profiles.csv ${prefix}_tracers.csv ${prefix}_front.csv"
