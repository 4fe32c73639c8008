"""The package's exception types.

Each subclasses the built-in exception a Gymnasium/SB3 user would catch for the same fault
(``ValueError`` for bad arguments, ``TypeError`` for a wrong space type), so existing
``except ValueError`` code keeps working.
"""

from __future__ import annotations


class ResidualMPPIError(Exception):
    """Base class of this package's errors."""


class SpaceMismatchError(ResidualMPPIError, ValueError):
    """An env, prior, model or dataset disagree on observation or action spaces."""


class UnsupportedSpaceError(ResidualMPPIError, TypeError):
    """A space type the package cannot plan in (e.g. ``Discrete`` actions)."""


class ShapeError(ResidualMPPIError, ValueError):
    """A user callable (dynamics, reward, prior) returned a tensor of the wrong shape."""


class MissingComponentError(ResidualMPPIError, ValueError):
    """An objective needs a component that was not given (e.g. ``basic_reward``)."""


class CorruptFileError(ResidualMPPIError, ValueError):
    """A saved model or dataset cannot be read or was written for something else."""
