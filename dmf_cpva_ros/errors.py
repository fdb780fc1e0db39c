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


class Interrupted(KeyboardInterrupt):
    """SIGINT (Ctrl-C) or SIGTERM arrived while a command ran: it stops at once, its complete
    outputs kept, and exits with 128 + the signal's number (130, 143).  A KeyboardInterrupt,
    so that every ``except KeyboardInterrupt`` and ``finally`` on the way out runs."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def did_you_mean(word, choices):
    """'; did you mean X?' for the choice nearest a mistyped ``word`` (difflib), or ''."""
    import difflib
    if not isinstance(word, str):
        return ''
    choices = [str(c) for c in choices]
    near = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    if not near:      # a case slip (k1 for K1) the ratio misses on short names
        near = [c for c in choices if c.lower() == word.lower()]
    return f'; did you mean {near[0]}?' if near else ''
