#!/bin/bash
# run from /work/scratch/newcomer; every output path under it
cd /work/scratch/newcomer
source /work/main/.venv/bin/activate
export OMP_NUM_THREADS=1
export PYTHONPATH=/work/scratch/newcomer
S=/work/scratch/newcomer
T="--env-id InvertedDoublePendulum-v5 --prior $S/idp_sac.zip --algo SAC"
run() { echo; echo "=== $1"; shift; echo "\$ $*"; timeout 300 nice -n 10 "$@" > $S/cli_out.txt 2>&1; rc=$?; echo "rc=$rc"; grep -v '^\s*$' $S/cli_out.txt | tail -n 4 | cut -c1-600; }
run "f4 learn-dynamics: --addon typo'd function name" residual-mppi learn-dynamics $T --trusted --steps 500 --addon idp_rewards:full_tsk --out $S/runs/cli_mlp4
run "f5 tune: --dynamics given the add-on (swap)" residual-mppi tune $T --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics idp_rewards:cart_target --trusted --trials 1 --seeds 0 --episode-steps 5
run "f7 tune: wrong --dynamics path" residual-mppi tune $T --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics $S/idp_mlp_typo.pt --trusted --trials 1 --seeds 0 --episode-steps 5
run "f9 tune: model of another env (shipped halfcheetah_mlp)" residual-mppi tune $T --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics halfcheetah_mlp --trusted --trials 1 --seeds 0 --episode-steps 5
run "f10 tune: discrete env CartPole-v1" residual-mppi tune --env-id CartPole-v1 --prior $S/idp_sac.zip --algo SAC --addon idp_rewards:cart_target --dynamics $S/idp_mlp.pt --trusted --trials 1 --seeds 0 --episode-steps 5
run "f13 learn-dynamics: wrong --algo for a SAC zip" residual-mppi learn-dynamics $T --trusted --steps 500 --out $S/runs/cli_mlp5 --algo PPO
run "f14 tune: --prior of another env (shipped pendulum_sac)" residual-mppi tune --env-id InvertedDoublePendulum-v5 --prior pendulum_sac --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics $S/idp_mlp.pt --trusted --trials 1 --seeds 0 --episode-steps 5
run "f15 tune: add-on returning (N,1)" residual-mppi tune $T --addon idp_bad:col --dynamics $S/idp_mlp.pt --trusted --trials 1 --seeds 0 --episode-steps 5
