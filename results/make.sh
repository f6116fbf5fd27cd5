#!/usr/bin/env bash
# Tables and figures of results/ from the study archives in runs/ (see results/README.md).
set -euo pipefail
cd "$(dirname "$0")/.."
R=results
if [ -f runs/table1.nc ]; then
  cp runs/table1.nc $R/table1.nc
  repose query runs/table1.nc --mean-over seed theta_s theta_fraction p_d p_d_bulk psi6 axis_order_s > $R/table1.txt
  { repose ordering runs/table1.nc --var theta_s --axis aspect
    repose ordering runs/table1.nc --var theta_fraction --axis aspect; } > $R/table1_ordering.txt
  repose reference runs/table1.nc > $R/table1_reference.txt
  repose plot line runs/table1.nc --x aspect --hue preparation --paper -o $R/table1_theta_s.png
  for a in 1 2 3; do for p in lattice drop; do
    repose plot packing runs/table1.nc --where aspect=$a --where preparation=$p --where seed=0 -o $R/fig2_aspect${a}_${p}.png
  done; done
fi
if [ -f runs/readings.nc ]; then  # the six readings at 705 elements (issue 12)
  cp runs/readings.nc $R/readings.nc
  repose query runs/readings.nc --mean-over seed theta_s theta_fraction p_d_bulk > $R/readings.txt
  { repose ordering runs/readings.nc --var theta_s --axis aspect
    repose ordering runs/readings.nc --var theta_s --axis reading; } > $R/readings_ordering.txt
  repose reference runs/readings.nc --axis aspect > $R/readings_reference.txt
  repose plot line runs/readings.nc --x aspect --hue reading --paper -o $R/readings_705_theta_s.png
fi
if [ -f runs/size.nc ]; then
  cp runs/size.nc $R/size.nc
  repose query runs/size.nc --mean-over seed theta_s theta_fraction surface_length_moved n_surface_grains > $R/size.txt
  for v in theta_s theta_fraction; do
    repose plot line runs/size.nc --x n_elements --hue aspect --var $v -o $R/size_$v.png
  done
fi
if [ -f runs/convergence_surface.nc ]; then
  cp runs/convergence_surface.nc $R/convergence_surface.nc
  { echo "# aqs increments 2 -> 1 -> 0.5 degrees (bracket 0.1)"
    repose convergence runs/convergence_surface.nc --axis tilt --chain 0,1,2 --tol 0.5 --var theta_s --var theta_fraction
    echo; echo "# bracket 0.1 -> 0.05 degrees (increments 0.5)"
    repose convergence runs/convergence_surface.nc --axis tilt --chain 2,3 --tol 0.5 --var theta_s --var theta_fraction
    echo; echo "# minimiser tolerance 1e-4 -> 1e-5 of a grain's weight (increments 2)"
    repose convergence runs/convergence_surface.nc --axis tilt --chain 0,4 --tol 0.5 --var theta_s --var theta_fraction
    echo; echo "# aqs (default) -> damped dynamic steps of 0.5 degrees, relaxed up to 500 time units"
    repose convergence runs/convergence_surface.nc --axis tilt --chain 0,5 --tol 0.5 --var theta_s --var theta_fraction
  } > $R/convergence_surface.txt
fi
if [ -f runs/aspect.nc ]; then
  cp runs/aspect.nc $R/aspect.nc
  repose query runs/aspect.nc --mean-over seed theta_s theta_fraction p_d_bulk > $R/aspect.txt
  repose plot phase runs/aspect.nc --x spacing --y aspect -o $R/aspect_phase.png
  repose plot line runs/aspect.nc --x aspect_ratio --with runs/table1.nc --paper -o $R/aspect_theta_s.png
  repose plot line runs/aspect.nc --x aspect_ratio --with runs/table1.nc --var p_d_bulk -o $R/aspect_p_d_bulk.png
fi
if [ -f runs/detector.nc ]; then
  cp runs/detector.nc $R/detector.nc
  repose query runs/detector.nc --mean-over seed theta_s > $R/detector.txt
  repose robustness runs/detector.nc --var theta_s > $R/detector_robustness.txt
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
if [ -f runs/mixed.nc ]; then  # at 705 elements (issue 12)
  cp runs/mixed.nc $R/mixed.nc
  repose query runs/mixed.nc --mean-over seed theta_s theta_fraction p_d p_d_bulk > $R/mixed.txt
  { repose ordering runs/mixed.nc --var theta_s --axis shape
    repose ordering runs/mixed.nc --var theta_fraction --axis shape; } > $R/mixed_ordering.txt
  repose reference runs/mixed.nc --axis shape --key aspect > $R/mixed_reference.txt
fi
for f in friction_contacts friction_plates; do  # static friction (issue 19)
  if [ -f runs/$f.nc ]; then
    x=$([ $f = friction_contacts ] && echo mu || echo mu_p)
    cp runs/$f.nc $R/$f.nc
    repose query runs/$f.nc --mean-over seed theta_s p_d_bulk > $R/$f.txt
    repose ordering runs/$f.nc --var theta_s --axis aspect > $R/${f}_ordering.txt
    repose reference runs/$f.nc --axis aspect > $R/${f}_reference.txt
    repose robustness runs/$f.nc --var theta_s > $R/${f}_robustness.txt
    for p in lattice drop; do
      repose plot line runs/$f.nc --x $x --hue aspect --where preparation=$p -o $R/${f}_${p}.png
    done
    repose plot phase runs/$f.nc --x $x --y aspect --where preparation=lattice -o $R/${f}_phase_lattice.png
    repose plot phase runs/$f.nc --x $x --y aspect --where preparation=drop -o $R/${f}_phase_drop.png
  fi
done
