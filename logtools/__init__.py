"""logtools: drive logs (candump, ASC, BLF, MF4, MCAP) + DBC + signal map -> canonical SI signals.

The only package that opens files.  Public API (names and meanings are fixed):

- ``load_dbc(path)`` -> ``cantools.database.Database``, loaded tolerantly (repairs warned once each);
- ``read_frames(path)`` -> ``Frames``: every frame of a log in columnar form;
- ``decode(frames, dbc)`` -> ``dict`` message name -> DataFrame of physical signal values;
- ``read_log(path, dbc=..., signal_map=..., rate_hz=...)`` -> canonical, resampled DataFrame;
- ``encode(messages, dbc)`` -> ``Frames`` and ``write_frames(frames, path)``: the writers' side.
"""

from __future__ import annotations

import importlib
from typing import Any

# decode and encode are eager: each shares its name with its module, and a lazily resolved name
# would be shadowed by the module object as soon as anything imported ``logtools.decode``.
from logtools.decode import decode
from logtools.encode import encode
from logtools.errors import (
    ConfigError,
    DbcError,
    LogFormatError,
    LogtoolsError,
    MissingSignalError,
    SignalMapError,
)
from logtools.frames import Frames

# Public name -> module that defines it; imported on first use so that `import logtools` stays
# cheap and each module can be developed and tested on its own.
_LAZY = {
    "load_dbc": "logtools.dbc",
    "load_signal_map": "logtools.signal_map",
    "SignalMap": "logtools.signal_map",
    "read_log": "logtools.canonical",
    "resample": "logtools.canonical",
    "read_frames": "logtools.readers",
    "write_frames": "logtools.writers",
    "write_mcap_signals": "logtools.writers",
    "read_mcap_signals": "logtools.readers",
}

__all__ = [
    "ConfigError",
    "DbcError",
    "Frames",
    "decode",
    "encode",
    "LogFormatError",
    "LogtoolsError",
    "MissingSignalError",
    "SignalMapError",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    module_name = _LAZY.get(name)
    if module_name is None:
        raise AttributeError(f"module 'logtools' has no attribute {name!r}")
    return getattr(importlib.import_module(module_name), name)
