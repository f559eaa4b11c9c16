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
