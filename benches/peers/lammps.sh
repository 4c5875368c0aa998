#!/usr/bin/env bash
# The LAMMPS peer of `faultmargin bench dem`: the same packing, contact law and time step run
# through Debian's LAMMPS (`lmp`, pair_style gran/hooke/history, 2D).
#
#   benches/peers/lammps.sh install
#       apt-get install -y lammps openmpi-bin (as root), unless `lmp` and `mpirun` are already
#       on the PATH.
#   benches/peers/lammps.sh run DATA STEPS KN KT GAMMA_N MU DT SKIN FX_ATOM FY_ATOM
#       Runs STEPS steps of the packing in the LAMMPS data file DATA (written by the bench:
#       types 1 = free, 2 = bottom wall, 3 = top wall) and prints one JSON line
#       {"engine":"lammps","atoms":N,"steps":S,"loop_time_s":T,"particle_steps_per_s":R,
#       "mpi_tasks":P,...} (P from LAMMPS's "% CPU use with P MPI tasks" line).
#       LAMMPS_NEWTON=on runs it with `newton on` (default off; on one process the two were
#       measured within 2 % of each other on both bench packings). LAMMPS_PROCS=N (default 1)
#       runs it on N MPI processes (`mpirun -np N --bind-to core`, LAMMPS's own spatial
#       decomposition; Open MPI's default binding for two processes, stated for the record):
#       the peer of faultmargin on N threads (which are not pinned).
#
# The model, matched to faultmargin's:
#   gran/hooke/history KN KT GAMMA_N 0 MU 0: normal force kn δ − m_eff γn v_n (not clipped),
#   tangential spring kt on the shear history with the Coulomb cap μ |F_n|, no tangential
#   damping; nve/sphere (sphere inertia 0.4 m r²) for the free grains; the bottom wall is not
#   integrated (its atoms stay put); the top-wall atoms share the averaged force plus the
#   applied load per atom (fix aveforce) and are integrated without rotation (fix nve), i.e. a
#   rigid wall that translates; pairs inside one wall are excluded; x periodic; the same skin,
#   checked every step.
set -euo pipefail

case "${1:-}" in
install)
    if command -v lmp >/dev/null 2>&1 && command -v mpirun >/dev/null 2>&1; then
        echo "lmp and mpirun already installed: $(command -v lmp), $(command -v mpirun)"
    else
        apt-get update
        DEBIAN_FRONTEND=noninteractive apt-get install -y lammps openmpi-bin
    fi
    ;;
run)
    if [ $# -ne 11 ]; then
        echo "usage: $0 run DATA STEPS KN KT GAMMA_N MU DT SKIN FX_ATOM FY_ATOM" >&2
        exit 2
    fi
    data=$(realpath "$2") steps=$3 kn=$4 kt=$5 gn=$6 mu=$7 dt=$8 skin=$9 fx=${10} fy=${11}
    dir=$(mktemp -d)
    trap 'rm -rf "$dir"' EXIT
    cat >"$dir/in.gran" <<LMP
units           si
dimension       2
atom_style      sphere
atom_modify     map array
boundary        p m p
newton          ${LAMMPS_NEWTON:-off}
comm_modify     vel yes
read_data       $data
group           free type 1
group           bottom type 2
group           top type 3
pair_style      gran/hooke/history $kn $kt $gn 0.0 $mu 0
pair_coeff      * *
neighbor        $skin bin
neigh_modify    delay 0 every 1 check yes exclude type 2 2 exclude type 3 3
timestep        $dt
fix             1 free nve/sphere
fix             2 top aveforce $fx $fy NULL
fix             3 top nve
fix             4 all enforce2d
variable        mtot equal mass(all)
thermo_style    custom step atoms ke v_mtot
thermo          $steps
run             20
run             $steps
LMP
    procs=${LAMMPS_PROCS:-1}
    launch=()
    if [ "$procs" != 1 ]; then
        # Open MPI refuses root without the flag (CI and these VMs run as root).
        launch=(mpirun --allow-run-as-root --bind-to core -np "$procs")
    fi
    # ${launch[@]+...}: an empty array under `set -u` is an error before bash 4.4.
    (cd "$dir" && ${launch[@]+"${launch[@]}"} lmp -in in.gran -log log.lammps -screen none) || {
        tail -5 "$dir/log.lammps" >&2
        exit 1
    }
    # "Loop time of T on P procs for S steps with N atoms" of the timed (second) run.
    line=$(grep "^Loop time of" "$dir/log.lammps" | tail -1)
    # "98.6% CPU use with 2 MPI tasks x 1 OpenMP threads": the mean per task, and the tasks
    # (absent from the log: null, not a failed run).
    cpu_line=$(grep "% CPU use with" "$dir/log.lammps" | tail -1 || true)
    cpu=$(echo "$cpu_line" | awk '{sub("%","",$1); print $1}')
    tasks=$(echo "$cpu_line" | awk '{print $5}')
    mass=$(awk '/Step +Atoms +KinEng +v_mtot/{getline; m=$4} END{print m}' "$dir/log.lammps")
    echo "$line" | awk -v mass="$mass" -v cpu="${cpu:-null}" -v tasks="${tasks:-null}" '{t=$4; p=$6; s=$9; n=$12;
        printf "{\"engine\":\"lammps\",\"atoms\":%d,\"steps\":%d,\"procs\":%d,\"mpi_tasks\":%s,\"loop_time_s\":%.6g,\"particle_steps_per_s\":%.6g,\"cpu_use_percent\":%s,\"total_mass_kg\":%s}\n", n, s, p, tasks, t, n*s/t, cpu, mass}'
    ;;
*)
    echo "usage: $0 install | run DATA STEPS KN KT GAMMA_N MU DT SKIN FX_ATOM FY_ATOM" >&2
    exit 2
    ;;
esac
