"""Files in and out, each kind in its own module.

- :mod:`~phasefilter._core.archive`: the checksummed, versioned ``.npz`` every saved object uses;
- :mod:`~phasefilter.io.session`: recorded sessions (:class:`phasefilter.Session`) and the
  crash-safe :class:`phasefilter.SessionRecorder`;
- :mod:`~phasefilter.io.demonstrations`: demonstrations as one CSV table;
- :mod:`~phasefilter.io.formats`: C3D and MCAP in, beliefs as MCAP out;
- :mod:`~phasefilter.io.nuisi`: the NuiSI v2 data set as demonstrations.

Nothing is imported here, so each module loads only what it needs.
"""
