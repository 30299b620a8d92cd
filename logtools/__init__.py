"""logtools: drive logs (candump, ASC, BLF, MF4, MCAP) + DBC + signal map -> canonical SI signals.

The only package that opens files.  Public API (names and meanings are fixed):

- ``load_dbc(path)`` -> ``cantools.database.Database``, loaded tolerantly (repairs warned once each);
- ``read_frames(path)`` -> ``Frames``: every frame of a log in columnar form;
- ``decode(frames, dbc)`` -> ``dict`` message name -> DataFrame of physical signal values;
- ``read_log(path, dbc=..., signal_map=..., rate_hz=...)`` -> canonical, resampled DataFrame.
"""
