"""One exception root for the package, a few subclasses, one per concern."""


class DmfCpvaError(Exception):
    """Root of every error this package raises on purpose (bad input, failed solve, bad bag)."""


class ConfigError(DmfCpvaError):
    """A config file or parameter is missing, malformed, out of range or inconsistent."""


class ModelError(DmfCpvaError):
    """The described chain cannot be built (not connected, impossible tuning, ...)."""


class SolverError(DmfCpvaError):
    """The integration diverged or produced non-finite values."""


class SignalError(DmfCpvaError):
    """A measured or recorded signal is unusable (NaN, non-monotonic, too short, empty)."""


class BagError(DmfCpvaError):
    """A bag directory or MCAP file is missing, malformed or cannot be written."""
