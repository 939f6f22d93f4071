# Sourced by run_top_down.sh, run_baselines.sh and publish_run.sh, so all make and name their stores one way
# (the baselines share the 64 px store of the top-down ablation) and evaluate the same cells.
# Expects the venv active and MUJOCO_GL set.
O=outputs/views
SPACES="default wide paper y2"  # the view spaces every run is evaluated on (and published from)

# label_free_store TASK SPACE SIZE [EPISODES]: EPISODES (300) episodes (seed 0) of TASK from SPACE's
# cameras at SIZE px, through export and import (no simulator labels), made once; sets $store to its
# path. A larger store's first 300 episodes are the 300-episode store's (the same seeds).
label_free_store() {
  local n=${4:-300} s=$O/${1}_${2}_${4:-300}_$3
  if [ ! -d $s.zarr ]; then
    # A killed generation leaves a partial store: resume it (a whole one returns at once) rather
    # than export what is there. The import lands under another name and is renamed when whole.
    anyview generate --task $1 --episodes $n --seed 0 --image-size $3 --view-space $2 --out $s.sim.zarr --workers 2 \
      $([ -d $s.sim.zarr ] && echo --resume)
    rm -rf $s.folder $s.part.zarr; anyview export $s.sim.zarr --format folder --out $s.folder
    anyview import $s.folder --out $s.part.zarr && mv $s.part.zarr $s.zarr && rm -rf $s.folder
  fi
  store=$s.zarr
}

# eval_spaces RUN TASK SEED...: 50 episodes per view space and seed, each skipped once written.
eval_spaces() {
  local run=$1 task=$2 seed sp out
  shift 2
  for seed in "$@"; do
    for sp in $SPACES; do
      out=$run/eval-$sp-$seed
      [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task $task --episodes 50 --seed $seed --view-space $sp --workers 2 --videos 2 --out $out
    done
  done
}
