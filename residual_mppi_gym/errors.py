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


class ComponentError(ResidualMPPIError, TypeError):
    """An argument holds another argument's kind of component (a reward as ``dynamics=``, a prior as a reward, ...)."""


class MissingComponentError(ResidualMPPIError, ValueError):
    """An objective needs a component that was not given (e.g. ``basic_reward``)."""


class CorruptFileError(ResidualMPPIError, ValueError):
    """A saved model or dataset cannot be read or was written for something else."""


class PriorError(ResidualMPPIError, ValueError):
    """The prior gave a non-finite action or distribution (e.g. NaN weights) for a real observation."""


class NonFiniteActionError(ResidualMPPIError, ValueError):
    """An action about to be executed, or handed to a wrapper, is not finite (NaN or inf)."""


class NonFiniteDataError(ResidualMPPIError, ValueError):
    """Data a model would learn from (a dataset row, a Minari episode, a file's arrays) hold NaN or inf."""


class NonFiniteFileError(NonFiniteDataError, CorruptFileError):
    """A file (checksum intact) holds non-finite data: refused as a corrupt file is (``except CorruptFileError`` catches it)."""


class NonFiniteModelError(ResidualMPPIError, ValueError):
    """A model's weights or normalisation statistics are not finite: it is neither returned by training nor saved.

    Attributes:
        history: Raised by a training loop, what the failed run did (its history object); else ``None``.
    """

    history: object = None


class UntrustedFileError(ResidualMPPIError, PermissionError):
    """Loading this file could execute code (an SB3 zip's pickled entries, a pickle) and it was not marked trusted."""


class ResidualMPPIWarning(UserWarning):
    """Something worked but probably not as meant (e.g. a safe action was executed instead of a plan)."""
