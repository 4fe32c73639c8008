"""Moved to :mod:`residual_mppi_gym.racing.build_split` (the racing case lives in one package, :mod:`residual_mppi_gym.racing`).

This old path still works: every name forwards there, with a ``DeprecationWarning``, and
``python -m residual_mppi_gym.dynamics.build_split ...`` (the command the shipped
``racetrack_split`` manifest records) runs the builder.
"""

from residual_mppi_gym.utils.deprecation import moved

__getattr__ = moved(__name__, "residual_mppi_gym.racing.build_split")

if __name__ == "__main__":
    from residual_mppi_gym.racing.build_split import main

    main()
