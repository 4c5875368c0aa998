#!/usr/bin/env bash
# The paper scenes as shipped (k_n = E d) at L = 72, 192 and 384 d, and the literal reading
# (k_n = 1e8 N/m, dt = 1.33e-6 s) at L = 72 d: 200 kPa/min, compression 15, to failure, each with
# its time series and its fig:dilation, fig:Kbeta and fig:theory SVGs. Run from the repository root with FAULTMARGIN_BIN pointing at a release build.
set -euo pipefail
B=${FAULTMARGIN_BIN:-target/release/faultmargin}
OUT=$(dirname "$0")
CACHE=${CACHE:-target/faultmargin-bench}
run() {
  local name=$1; shift
  /usr/bin/time -f "%e s wall, %M kB max resident" "$B" simulate "$@" --rate 200kPa/min \
    --compression 15 --no-progress --cache-dir "$CACHE" --out "$OUT/$name.csv" --svg "$OUT/$name" --json \
    > "$OUT/$name.json" 2> "$OUT/$name.stderr"
}
for L in 72 192 384; do
  run "derived_L$L" --scene "configs/paper_L$L.toml"
done
run given_L72 --scene configs/paper_L72.toml --set 'grains.normal_stiffness_source="given"' \
  --set grains.time_step_s=1.33e-6
# The packing's own friction: the L = 72 d layer drained (pore pressure uniform at P^b), on the
# mean ramp, at τ = 0.15 σn.
run drained_ramp_L72_tau015 --scene configs/paper_L72.toml --drained \
  --set 'injection.protocol="ramp"' --set fault.shear_stress_pa=1.5e4
