#!/bin/bash
# Table 1 at the paper's K (issue 17): all seven methods, 20 seeds, task by task, into results/table1/<task>-K<K>.
# ~55 core-hours on the 2-core development CPU (docs/results.md, "What Table 1 at the paper's K costs"): every
# command resumes its run directory episode by episode, so rerun this script after an interruption; the RL
# baselines' rows (docs/rl_baselines.md) join the same directories with `--methods residual-sac,fulltask-sac`.
# Run from the repository root with the package installed (make setup; . .venv/bin/activate).
set -e
methods=prior,greedy,full,guided,valued,residual,residual-fewshot
common="--methods $methods --episodes 20 --order seed --workers 0 --threads 1"
# the task presets carry the paper's K and T
residual-mppi evaluate --task halfcheetah $common --out results/table1/halfcheetah-K10000  # K = 10,000, T = 2
residual-mppi evaluate --task swimmer $common --out results/table1/swimmer-K5000           # K = 5,000, T = 5
residual-mppi evaluate --task ant $common --out results/table1/ant-K5000                   # K = 5,000, T = 5
residual-mppi evaluate --task hopper $common --out results/table1/hopper-K10000            # K = 10,000, T = 8
residual-mppi pattern results/table1/halfcheetah-K10000 results/table1/swimmer-K5000 results/table1/ant-K5000 \
    results/table1/hopper-K10000
