"""Exceptions tibki raises for bad input; each message names the field, file or value."""


class TibkiError(ValueError):
    """Base class of tibki's input errors."""


class ConfigError(TibkiError):
    """A configuration value is missing, unknown or out of range."""


class ScanError(TibkiError):
    """A scan or training set has the wrong shape, dtype, labels or values."""


class ExtentError(ScanError):
    """Points fall outside the extent the map was built for."""


class MapFileError(TibkiError):
    """A map file is missing, truncated, of another version, or not a tibki map."""


class InputWarning(UserWarning):
    """Input that tibki reads anyway, but not as it stands (extra tokens, bad records skipped, …);
    each message names the file and says what was done."""


class ExportError(TibkiError):
    """An export format is unknown, needs a library that is not installed, or does not fit the map."""
