"""Pipelines: what builds the shipped files and studies built on them, each writing a manifest.

Each is a runnable module, ``python -m residual_mppi_gym.pipelines.<name>``, but ``learn_dynamics``, whose command
is the CLI's (``residual-mppi learn-dynamics``, :mod:`residual_mppi_gym.cli.learn`).

======================================  ==================================================================
:mod:`~.learn_dynamics`                 a dynamics model from a prior: collect with noise, train, held-out errors
:mod:`~.build_dynamics`                 the shipped MLP dynamics models of the MuJoCo tasks
:mod:`~.build_split`                    the shipped split-state models of the racing case
:mod:`~.train_prior`                    an SB3 prior with checkpoints, resumable, and its manifest
:mod:`~.imitation`                      a behaviour-cloned prior from an expert's demonstrations
:mod:`~.train_rl_baseline`              the paper's Residual-SAC and Fulltask-SAC baselines (on ``train_prior``)
:mod:`~.fidelity`                       how well a model ranks the planner's samples against the simulator
:mod:`~.dynamics_study`                 the dynamics-model study (architectures, data, horizons)
======================================  ==================================================================

Their parts, one concept a module: :mod:`~.collection` (the data a model learns from), :mod:`~.dynamics_report`
(what it is worth on held-out episodes), :mod:`~.arguments` (a prior from command-line words),
:mod:`~.prior_checkpoints`, :mod:`~.prior_evaluation` and :mod:`~.replay_refill` (a prior training run's).

They sit above the core (planner, priors, dynamics models, wrappers), the assets and the task presets,
and below the evaluation harness and the command line (``tests/test_layers.py``).
"""
