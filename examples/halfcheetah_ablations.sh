#!/bin/bash
# The paper's planning ablations on HalfCheetah (K=1000 base, 300-step episodes, 3 seeds).
set -e
# run from the repository root with the package installed (make setup; . .venv/bin/activate)
common="--task halfcheetah --methods guided,residual --episodes 3 --samples 1000 --max-steps 300 --workers 0 --threads 1"
residual-mppi ablate $common --axis horizon --values 1,2,4,8 --out runs/ablation/halfcheetah-horizon
residual-mppi ablate $common --axis omega --values 1e-7,1e-3,1e-2,1e-1 --out runs/ablation/halfcheetah-omega
residual-mppi ablate $common --axis temperature --values 1e-5,5e-5,2.5e-4,1e-3 --out runs/ablation/halfcheetah-temperature
residual-mppi ablate $common --axis noise --values 0.05,0.13,0.3,0.6 --out runs/ablation/halfcheetah-noise
residual-mppi ablate $common --axis samples --values 100,300,1000,3000 --out runs/ablation/halfcheetah-samples
