#!/usr/bin/env bash
# Tables and figures of results/ from the study archives in runs/ (see results/README.md).
set -euo pipefail
cd "$(dirname "$0")/.."
R=results
if [ -f runs/table1.nc ]; then
  cp runs/table1.nc $R/table1.nc
  repose query runs/table1.nc --mean-over seed theta_s p_d p_d_bulk theta_moving psi6 axis_order_s > $R/table1.txt
  repose ordering runs/table1.nc --var theta_s --axis aspect > $R/table1_ordering.txt
  repose plot line runs/table1.nc --x aspect --hue preparation --paper -o $R/table1_theta_s.png
  for a in 1 2 3; do for p in lattice drop; do
    repose plot packing runs/table1.nc --where aspect=$a --where preparation=$p --where seed=0 -o $R/fig2_aspect${a}_${p}.png
  done; done
fi
if [ -f runs/readings.nc ]; then
  cp runs/readings.nc $R/readings_dimer.nc
  repose query runs/readings.nc --mean-over seed theta_s p_d p_d_bulk theta_moving > $R/readings_dimer.txt
  repose ordering runs/readings.nc --var theta_s --axis reading > $R/readings_dimer_ordering.txt
  repose ordering runs/readings.nc --var p_d_bulk --axis reading >> $R/readings_dimer_ordering.txt
fi
if [ -f runs/sensitivity.nc ]; then
  cp runs/sensitivity.nc $R/sensitivity.nc
  repose robustness runs/sensitivity.nc --where aspect=2 > $R/sensitivity_robustness.txt
  repose robustness runs/sensitivity.nc --where aspect=1 >> $R/sensitivity_robustness.txt
fi
if [ -f runs/collapse.nc ]; then
  cp runs/collapse.nc $R/collapse.nc
  repose query runs/collapse.nc --mean-over seed slope_deg vx_std vx_pulse vx_peak_frequency > $R/collapse.txt
  repose plot series runs/collapse.nc --where seed=0 --where preparation=lattice --offset 0.4 -o $R/fig4_vx_lattice.png
  repose plot series runs/collapse.nc --where seed=0 --where preparation=drop --offset 0.4 -o $R/fig4_vx_drop.png
fi
if [ -f runs/smooth_floor.nc ]; then
  cp runs/smooth_floor.nc $R/smooth_floor.nc
  repose query runs/smooth_floor.nc --mean-over seed slope_deg at_rest > $R/smooth_floor.txt
fi
if [ -f runs/convergence.nc ]; then
  cp runs/convergence.nc $R/convergence.nc
  { repose convergence runs/convergence.nc --axis tilt --chain 0,1,2,3 --tol 0.5 \
      --var theta_s --var theta_moving --var theta_onset --var theta_cumulative
    echo; echo "# relaxation cap: 0.25 degree steps, relax_max 500 -> 2000"
    repose convergence runs/convergence.nc --axis tilt --chain 2,4 --tol 0.5 \
      --var theta_s --var theta_moving
    echo; echo "# ramps: 1e-2 -> 3e-3 -> 1e-3 degree per time unit, then the finest steps"
    repose convergence runs/convergence.nc --axis tilt --chain 5,6,7,3 --tol 0.5 \
      --var theta_s --var theta_moving --var theta_onset --var theta_cumulative
  } > $R/convergence.txt
  for p in lattice drop; do
    repose plot line runs/convergence.nc --x tilt --hue aspect --where preparation=$p -o $R/convergence_$p.png
  done
fi
if [ -f $R/readings_all.nc ]; then
  repose plot line $R/readings_all.nc --x aspect --hue reading --paper -o $R/readings_theta_s.png
fi
if [ -f runs/overdamped.nc ]; then
  cp runs/overdamped.nc $R/overdamped.nc
  repose query runs/overdamped.nc --mean-over seed theta_s theta_moving p_d p_d_bulk > $R/overdamped.txt
  repose ordering runs/overdamped.nc --var theta_s --axis aspect > $R/overdamped_ordering.txt
fi
if [ -f runs/mixed.nc ]; then
  cp runs/mixed.nc $R/mixed.nc
  repose query runs/mixed.nc --mean-over seed theta_s theta_moving p_d p_d_bulk > $R/mixed.txt
  { repose ordering runs/mixed.nc --var theta_s --axis shape
    repose ordering runs/mixed.nc --var theta_moving --axis shape; } > $R/mixed_ordering.txt
fi
