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
if [ -f runs/readings_slow.nc ]; then  # the slow-drop reading, all three shapes (issue 21)
  # made by: repose run studies/readings.toml -o runs/readings_slow.nc --workers 2 \
  #   --set 'grid.zip.reading.preparation=["drop"]' --set 'grid.zip.reading.feed=["slow"]' \
  #   --set 'grid.zip.reading.damping_mass=["element"]' --set 'grid.zip.reading.shake_cycles=[0]' \
  #   --set 'grid.zip.reading.plate_friction=["viscous"]' --set 'grid.zip.reading.mode=["aqs"]'
  cp runs/readings_slow.nc $R/readings_slow.nc
  repose query runs/readings_slow.nc --mean-over seed theta_s p_d p_d_bulk psi6 > $R/readings_slow.txt
  repose ordering runs/readings_slow.nc --var theta_s --axis aspect > $R/readings_slow_ordering.txt
  repose reference runs/readings_slow.nc --axis aspect > $R/readings_slow_reference.txt
  repose plot line runs/readings_slow.nc --x aspect --paper --where reading=0 -o $R/readings_slow_theta_s.png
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
if [ -f runs/collapse.nc ]; then  # issue 20: Theta_r and the flow styles
  cp runs/collapse.nc $R/collapse.nc
  FLOW="slope_deg qs_slope_deg height end_reason collapse_time motion_time vx_peak pulse_count
    pulse_amplitude pulse_interval pulse_interval_cv vx_autocorr_peak pulse_ke_share
    moving_fraction_mean moving_fraction_max flow_speed motion_thickness surface_share
    rotational_share turned_fraction shear_alignment displacement_correlation lattice_order"
  repose query runs/collapse.nc --mean-over seed $FLOW > $R/collapse.txt
  for v in slope_deg vx_peak pulse_amplitude pulse_interval_cv vx_autocorr_peak pulse_ke_share \
      moving_fraction_mean motion_thickness surface_share rotational_share turned_fraction \
      shear_alignment flow_speed motion_time; do
    repose ordering runs/collapse.nc --var $v --axis aspect
  done > $R/collapse_ordering.txt
  # the archive holds lattice and stream drops (preparation_kind 0, 1; the slow drops not run)
  k=0; for p in lattice stream; do
    repose plot series runs/collapse.nc --where seed=0 --where preparation_kind=$k --offset 0.2 \
      --tmax 4000 -o $R/fig4_vx_$p.png
    k=$((k + 1))
  done
  for a in 1 2 3; do
    repose plot collapse runs/collapse.nc --where preparation_kind=0 --where aspect=$a \
      --where seed=0 --at 300 --at 320 --span 20 -o $R/fig3_aspect${a}_lattice.png
  done
fi
if [ -f runs/collapse_theta_s.nc ]; then
  cp runs/collapse_theta_s.nc $R/collapse_theta_s.nc
  repose query runs/collapse_theta_s.nc --mean-over seed theta_s theta_fraction fail_style \
    fail_thickness fail_surface_share fail_coherence fail_alignment fail_moved_fraction \
    p_d_bulk > $R/collapse_theta_s.txt
  repose query runs/collapse_theta_s.nc theta_s fail_style fail_thickness fail_coherence \
    fail_alignment > $R/collapse_theta_s_cases.txt
  if [ -f runs/collapse.nc ]; then
    repose angles runs/collapse.nc runs/collapse_theta_s.nc --pool preparation_kind \
      --plot $R/theta_r_theta_s.png \
      > $R/theta_r_theta_s.txt
  fi
  # how often a sheared block: Fisher's exact test of the 'block' share, monomers against
  # dimers and dimers against trimers, per preparation
  python3 - runs/collapse_theta_s.nc > $R/collapse_theta_s_fisher.txt <<'PY'
import sys
import numpy as np
import xarray as xr
from scipy.stats import fisher_exact
ds = xr.open_dataset(sys.argv[1])
print("fail_style = block: count of piles per shape; one-sided Fisher exact test a > b")
for k in ds.preparation_kind.values:
    sub = ds.sel(preparation_kind=k)
    name = f"{sub.preparation.item()} {sub.feed.item()}"
    counts = {}
    for a in sub.aspect.values:
        st = np.asarray(sub.fail_style.sel(aspect=a).values).astype(str)
        st = st[(st != "") & (st != "nan")]
        counts[int(a)] = (int(np.sum(st == "block")), int(st.size))
    print(name, {a: f"{b}/{n}" for a, (b, n) in counts.items()})
    for a, b in ((1, 2), (2, 3), (1, 3)):
        (ba, na), (bb, nb) = counts[a], counts[b]
        if na and nb:
            p = fisher_exact([[ba, na - ba], [bb, nb - bb]], alternative="greater").pvalue
            print(f"  aspect {a} > {b}: p = {p:.3g}")
PY
fi
if [ -f runs/collapse_theta_s.nc ]; then  # a displacement picture per failure style (re-run)
  for c in "0 1 0 block" "0 2 0 block" "0 2 4 surface" "1 2 5 bulk"; do
    set -- $c
    repose plot avalanche runs/collapse_theta_s.nc --where preparation_kind=$1 --where aspect=$2 \
      --where seed=$3 -o $R/fail_aspect$2_kind$1_seed$3_$4.png
  done
fi
if [ -f runs/table1_failure.nc ]; then  # how often ordered dimers fail by a block, 20 seeds
  cp runs/table1_failure.nc $R/table1_failure.nc
  repose query runs/table1_failure.nc --mean-over seed theta_s fail_style fail_thickness \
    fail_coherence fail_alignment > $R/table1_failure.txt
  repose query runs/table1_failure.nc theta_s fail_style fail_thickness fail_coherence \
    fail_alignment >> $R/table1_failure.txt
  python3 - runs/table1_failure.nc >> $R/table1_failure.txt <<'PY'
import sys
import numpy as np
import xarray as xr
from scipy.stats import binomtest
ds = xr.open_dataset(sys.argv[1])
for a in ds.aspect.values:
    st = np.asarray(ds.fail_style.sel(aspect=a).values).astype(str).ravel()
    st = st[(st != "") & (st != "nan")]
    k = int(np.sum(st == "block"))
    ci = binomtest(k, st.size).proportion_ci(0.95, method="exact")
    print(f"aspect {a}: fail_style = block in {k} of {st.size} piles, "
          f"{k / st.size:.2f} (95 % Clopper-Pearson {ci.low:.2f}-{ci.high:.2f})")
PY
fi
if [ -f runs/smooth_floor.nc ]; then
  cp runs/smooth_floor.nc $R/smooth_floor.nc
  repose query runs/smooth_floor.nc --mean-over seed slope_deg height end_reason creep_rate \
    height_rate collapse_time qs_status qs_slope_deg qs_height qs_moved_fraction qs_shift \
    > $R/smooth_floor.txt
  { for f in rough smooth; do
      repose ordering runs/smooth_floor.nc --var slope_deg --axis aspect --where floor=$f
      repose ordering runs/smooth_floor.nc --var qs_slope_deg --axis aspect --where floor=$f
    done
    repose ordering runs/smooth_floor.nc --var slope_deg --axis floor
    repose ordering runs/smooth_floor.nc --var qs_slope_deg --axis floor; } > $R/smooth_floor_ordering.txt
  repose plot creep runs/smooth_floor.nc --hue floor -o $R/smooth_floor_log_t.png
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
if [ -f runs/friction_tilt.nc ]; then  # the frictional aqs against steps (benchmarks/friction_tilt.md)
  cp runs/friction_tilt.nc $R/friction_tilt.nc
  { repose convergence runs/friction_tilt.nc --axis mode --chain 1,0 --tol 0.5
    repose query runs/friction_tilt.nc --mean-over seed theta_s theta_small force_evaluations tilt_wall_time
  } > $R/friction_tilt.txt
fi
if [ -f runs/smooth_floor_friction.nc ]; then  # the smooth floor under static friction (issue 19)
  cp runs/smooth_floor_friction.nc $R/smooth_floor_friction.nc
  repose query runs/smooth_floor_friction.nc --mean-over seed slope_deg height end_reason collapse_time moving_fraction_max qs_slope_deg > $R/smooth_floor_friction.txt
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
      repose plot line runs/$f.nc --x $x --hue aspect --where preparation=$p --paper -o $R/${f}_${p}.png
    done
    repose plot phase runs/$f.nc --x $x --y aspect --where preparation=lattice -o $R/${f}_phase_lattice.png
    repose plot phase runs/$f.nc --x $x --y aspect --where preparation=drop -o $R/${f}_phase_drop.png
  fi
done
