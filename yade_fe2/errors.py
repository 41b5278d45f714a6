"""Typed errors of yade-fe2; each message says what is wrong and how to fix it."""


class Fe2Error(Exception):
    """Base class of every error raised by yade-fe2."""


class InputError(Fe2Error, ValueError):
    """A parameter or a file given by the user is invalid."""


class YadeNotFoundError(Fe2Error, ImportError):
    """YADE's Python libraries cannot be found or imported."""


class CellFormatError(Fe2Error, ValueError):
    """A cell file cannot be read: wrong format, newer version or missing fields."""


class ConvergenceError(Fe2Error, RuntimeError):
    """A solver did not reach equilibrium; carries the state and residual for inspection.

    Attributes
    ----------
    residual : float
        Relative unbalanced force (or macro residual) at the last iteration.
    state : object
        The solver state at failure (a :class:`~yade_fe2.cell.Cell` for GEM cells).
    """

    def __init__(self, message, residual=float("nan"), state=None):
        super().__init__(message)
        self.residual = residual
        self.state = state
