"""Errors raised by the data layer. Every message names the offending file or token and what is wrong."""
from __future__ import annotations


class DataError(ValueError):
    """Malformed or inconsistent OpenScene data (bad pickle, missing key, wrong shape, unknown token)."""


class MissingDataError(DataError, FileNotFoundError):
    """A file the data layer needs (log pickle, camera JPEG, LiDAR .pcd, map) does not exist.

    Subclasses both :class:`DataError` and :class:`FileNotFoundError` so callers may catch either.
    """


class MapUnavailableError(DataError):
    """A scene's ``map_api`` was needed but no map could be resolved for it (see ``navsim_ext.common.maps``)."""


class MissingKeyError(DataError, KeyError):
    """A frame dict (or its ``anns`` / ``cams`` entry) lacks a key the loader reads; a ``KeyError`` as in NAVSIM."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class UnknownTokenError(DataError, KeyError):
    """A scene token that the loader does not hold (other split, filtered out, or not a current-frame token)."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""
