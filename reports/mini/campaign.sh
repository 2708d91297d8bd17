#!/usr/bin/env bash
# The mini scale's campaign (the paper's tables), one sweep a step, in order. Every step resumes
# from the cache; a step done leaves a marker in $CAMPAIGN_DONE, so a restart goes on where the
# last one stopped (a killed step resumes from its checkpoints). The pins make each stage's key
# the same on either CPU kind. Run it in the background from the repository root:
#   nohup setsid bash reports/mini/campaign.sh > campaign.log 2>&1 &
# Each step done writes its tables (and figures) into reports/mini and archives its runs in
# reports/mini/runs: commit them.
set -euo pipefail
cd "$(dirname "$0")/../.."
done_dir=${CAMPAIGN_DONE:-.ia_bench_cache/campaign}
mkdir -p "$done_dir"
pins=(scale=mini rl.checkpoint_replay=true pretrain.precision=fp32 rl.encoder_precision=int8)

# step NAME EXPERIMENT OUTPUTS SWEEP-ARGS...: the sweep, then its experiment's report, of which
# OUTPUTS (tables and figures, comma-separated) go to reports/mini (the rest of reports/mini is
# other experiments'), its runs archived in reports/mini/runs: uncommitted, they outlive the store
step() {
  local name=$1 experiment=$2 outputs=${3//,/ } tables=() out
  shift 3
  [[ -e $done_dir/$name ]] && return 0
  echo "$(date -u +%FT%TZ) $name: python -m ia_bench -m --config-dir sweeps $* ${pins[*]}"
  python -m ia_bench -m --config-dir sweeps "$@" "${pins[@]}"
  for output in $outputs; do [[ $output == figure7 ]] || tables+=("$output"); done
  out=$(mktemp -d)
  python -m ia_bench.report --archive reports/mini/runs --experiment "$experiment" \
    --tables "$(IFS=,; echo "${tables[*]}")" --out "$out"
  for output in $outputs; do
    cp "$out/$output".* reports/mini/
    [[ ! -e $out/${output}_improvement.csv ]] || cp "$out/${output}_improvement.csv" reports/mini/
  done
  rm -r "$out"
  touch "$done_dir/$name"
  echo "$(date -u +%FT%TZ) $name: done"
}

# The studies that read a Table 1 agent's snapshots (the stability study's bag at half the
# training, Figure 7's curves) run beside its seed's table, while the cache holds them: a new
# machine starts with an empty cache, and a lost agent is trained again. CAMPAIGN_SEEDS orders
# the seeds (a machine that lost a done seed's agents may take it last, e.g. "3 1 2"). Figure 7 is
# on seed 3: seed 2's agents, trained first for it, were lost with their machine.
figure7_seed=3
for seed in ${CAMPAIGN_SEEDS:-1 2 3}; do
  step "table1_seed$seed" table1_encoders table1 --config-name table1_encoders "seed=$seed"
  step "stability_seed$seed" stability_seeds stability --config-name stability_seeds "seed=$seed"
  if [[ $seed == "$figure7_seed" ]]; then
    step figure7 figure7_curves resources,figure7 --config-name figure7_curves "seed=$seed" encoder=all,notl,noseg,random
  fi
done
step figure7_rl_only figure7_curves resources,figure7 --config-name figure7_curves "seed=$figure7_seed" encoder=dqn84,dqn  # read no Table 1 agent: after the seeds
# Tables 2 and 3 on the seeds whose All agent (their reference row, Table 1's) this machine's
# cache holds last: seed 3's Table 1 and seed 1's stability study.
step table2 table2_reward_actions table2 --config-name table2_reward_actions seed=1,3
step table3 table3_generalisation table3 --config-name table3_generalisation seed=1,3
step supplementary supplementary_temporal supplementary --config-name supplementary_temporal seed=1
step table4 table4_carla_benchmark table4,table4_test_weathers --config-name table4_carla_benchmark seed=1
step oracle oracle_mini oracle --config-name config 'stages=[train,evaluate]' encoder=explicit seed=1,2 mlflow.experiment=oracle_mini
# No TL state's TL cell has n = 2 (seed 1's agent met no light, no value): one seed more of that row
step table1_notl_seed4 table1_encoders table1 --config-name table1_encoders seed=4 encoder=notl
step figure7_resnet figure7_curves resources,figure7 --config-name figure7_curves "seed=$figure7_seed" encoder=resnet_scratch  # ~8 h of learner: last
