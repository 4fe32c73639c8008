#!/bin/bash
# run from /work/scratch/newcomer; every output path under it
cd /work/scratch/newcomer
source /work/main/.venv/bin/activate
export OMP_NUM_THREADS=1
S=/work/scratch/newcomer
T="--env-id InvertedDoublePendulum-v5 --prior $S/idp_sac.zip --algo SAC"
run() { echo; echo "=== $1"; shift; echo "\$ $*"; timeout 300 nice -n 10 "$@" > $S/cli_out.txt 2>&1; rc=$?; echo "rc=$rc"; grep -v '^\s*$' $S/cli_out.txt | tail -n 4 | cut -c1-600; }
run "f1 learn-dynamics: wrong prior path" residual-mppi learn-dynamics $T --trusted --steps 500 --out $S/runs/cli_mlp1 --prior $S/idp_sac_typo.zip
run "f2 learn-dynamics: wrong flag --stepz" residual-mppi learn-dynamics $T --trusted --stepz 500 --out $S/runs/cli_mlp2
run "f3 learn-dynamics: no --trusted on own zip" residual-mppi learn-dynamics $T --steps 500 --out $S/runs/cli_mlp3
run "f4 learn-dynamics: --addon typo'd function name" residual-mppi learn-dynamics $T --trusted --steps 500 --addon idp_rewards:full_tsk --out $S/runs/cli_mlp4
run "f5 tune: --dynamics given the add-on (swap)" residual-mppi tune $T --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics idp_rewards:cart_target --trusted --trials 1 --seeds 0 --episode-steps 5
run "f6 tune: --addon given the model file (swap)" residual-mppi tune $T --addon $S/idp_mlp.pt --basic idp_rewards:env_reward --dynamics idp_rewards:cart_target --trusted --trials 1 --seeds 0 --episode-steps 5
run "f7 tune: wrong --dynamics path" residual-mppi tune $T --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics $S/idp_mlp_typo.pt --trusted --trials 1 --seeds 0 --episode-steps 5
run "f8 tune: misspelt flag --trail" residual-mppi tune $T --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics $S/idp_mlp.pt --trusted --trail 1 --seeds 0 --episode-steps 5
run "f9 tune: model of another env (shipped halfcheetah_mlp)" residual-mppi tune $T --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics halfcheetah_mlp --trusted --trials 1 --seeds 0 --episode-steps 5
run "f10 tune: discrete env CartPole-v1" residual-mppi tune --env-id CartPole-v1 --prior $S/idp_sac.zip --algo SAC --addon idp_rewards:cart_target --dynamics $S/idp_mlp.pt --trusted --trials 1 --seeds 0 --episode-steps 5
run "f11 demo: unknown task" residual-mppi demo --task idp
run "f12 tune: --seeds bad range" residual-mppi tune $T --addon idp_rewards:cart_target --basic idp_rewards:env_reward --dynamics $S/idp_mlp.pt --trusted --trials 1 --seeds 3-0 --episode-steps 5
run "f13 learn-dynamics: wrong --algo for a SAC zip" residual-mppi learn-dynamics $T --trusted --steps 500 --out $S/runs/cli_mlp5 --algo PPO
