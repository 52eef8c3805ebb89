"""Where the live service's samples come from: a :class:`Source` protocol and two sources.

- :class:`LslSource`: a Lab Streaming Layer inlet (``pylsl``, the ``live`` extra), found by
  stream name or type, with an optional marker stream whose markers start a new trial. Its
  stamps are the stream's own timestamps moved onto this machine's LSL clock with the
  inlet's ``time_correction`` (measured once per connection, so differences between samples
  are exactly the sender's); a lost stream is waited for and reconnected;
- :class:`ArraySource`: recorded samples (arrays or a :class:`phasefilter.Session`), as fast
  as the service takes them or paced at their real rate: the way to run the service on a
  file, and what the tests compare against.

A source of your own (a ZeroMQ socket, a robot driver's callback) needs the four members of
:class:`Source`.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.validation import check_float_array, check_scalar
from phasefilter.live.messages import Marker, Sample

log = logging.getLogger("phasefilter.live")

#: Seconds a read waits at most, so the service loop notices a stop request quickly.
POLL_S = 0.05


@runtime_checkable
class Source(Protocol):
    """What the service reads samples from.

    Attributes
    ----------
    name : str
        Shown in logs and written into recordings (e.g. ``"lsl:mocap"``).
    n_channels : int
        Values per sample, known after :meth:`connect`.
    finished : bool
        True once no more samples will come (a recording played to its end); a live
        stream never finishes.
    units : str or None
        The unit of the channels where the stream declares one (checked at connect).
    """

    name: str
    n_channels: int
    finished: bool
    units: str | None

    def clock(self) -> float:
        """Now, on the clock of the stamps (s): the service's lag is ``clock() - stamp``."""

    def connect(self, timeout: float) -> None:
        """Open the source; ``TimeoutError`` when it is not there within ``timeout`` s."""

    def read(self, timeout: float) -> list[Sample | Marker]:
        """The events available now, in stamp order; waits at most ``timeout`` s for one."""

    def close(self) -> None:
        """Release the source (idempotent)."""


class ArraySource:
    """Recorded samples played into the service.

    Parameters
    ----------
    t : array_like, shape (n_samples,)
        Sample times (s, increasing); stamps are ``start + t``.
    y : array_like, shape (n_samples, n_channels)
        Samples (NaN = occluded).
    realtime : bool
        Release each sample only once its time has come (a live stream's pace), with
        ``start`` taken at :meth:`connect` on the clock ``clock``; otherwise everything at
        once, one sample a read.
    start : float, optional
        Stamp of ``t = 0`` (default 0; with ``realtime`` the clock at connect).
    markers : sequence of (float, str), optional
        Markers at times ``t`` (same clock as ``t``).
    clock : callable, optional
        The service clock (``time.monotonic`` by default, ``pylsl.local_clock`` to match LSL).
    name : str
    """

    def __init__(
        self,
        t: ArrayLike,
        y: ArrayLike,
        *,
        realtime: bool = False,
        start: float | None = None,
        markers: Any = (),
        clock: Any = None,
        name: str = "array",
    ) -> None:
        self._t = check_float_array(t, "t", ndim=1)
        self._y = check_float_array(y, "y", ndim=2, allow_nan=True)
        if self._y.shape[0] != self._t.shape[0]:
            raise ValueError(
                f"Expected y with {self._t.shape[0]} rows to match t, got {self._y.shape}"
            )
        if self._t.size > 1 and np.any(np.diff(self._t) < 0):
            raise ValueError("Expected t non-decreasing (the samples in time order)")
        self._markers = sorted((check_scalar(m, "marker time"), str(s)) for m, s in markers)
        self.realtime = bool(realtime)
        self._start = None if start is None else check_scalar(start, "start")
        self._clock = clock or time.monotonic
        self.name = name
        self.n_channels = self._y.shape[1]
        self.units: str | None = None
        self._next = 0
        self._next_marker = 0
        self._read_at = (0.0, 0.0)  # (stamp, perf_counter) of the latest read

    def clock(self) -> float:
        """The replay clock; as fast as possible, each sample counts as arriving when read."""
        if self.realtime:
            return float(self._clock())
        stamp, at = self._read_at
        return stamp + (time.perf_counter() - at)

    @classmethod
    def from_session(cls, session: Any, **kwargs: Any) -> ArraySource:
        """A source that plays a :class:`phasefilter.Session`."""
        kwargs.setdefault("name", str(session.metadata.get("source", "session")))
        return cls(session.t, session.y, **kwargs)

    @property
    def finished(self) -> bool:
        """Whether every sample has been read."""
        return self._next >= self._t.size

    def connect(self, timeout: float) -> None:
        """Start the clock of a real-time replay."""
        if self._start is None:
            self._start = float(self._clock()) if self.realtime else 0.0

    def read(self, timeout: float) -> list[Sample | Marker]:
        """The next sample (and the markers before it); paced when ``realtime``."""
        if self._start is None:
            raise ValueError("Expected connect() before read()")
        if self.finished:
            return []
        due = self._start + self._t[self._next]
        if self.realtime:
            wait = due - float(self._clock())
            if wait > timeout:
                time.sleep(max(timeout, 0.0))
                return []
            if wait > 0:
                time.sleep(wait)
        events: list[Sample | Marker] = []
        while self._next_marker < len(self._markers):
            tm, text = self._markers[self._next_marker]
            if self._start + tm > due:
                break
            events.append(Marker(self._start + tm, text))
            self._next_marker += 1
        events.append(Sample(float(due), self._y[self._next].copy()))
        self._read_at = (float(due), time.perf_counter())
        self._next += 1
        return events

    def close(self) -> None:
        """Nothing to release."""


def _lsl() -> Any:
    try:
        import pylsl
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(
            'pylsl is needed for LSL streams; install it with pip install "phasefilter[live]"',
            name="pylsl",
        ) from exc
    return pylsl


def _predicate(query: str) -> str:
    """The LSL query matching a stream by name or by type."""
    return f"name='{query}' or type='{query}'"


#: Seconds to keep listening once a stream is found, so that a second one of the same name
#: (a decoy, a forgotten sender) is seen before one is picked.
SETTLE_S = 0.3


def resolve(query: str, timeout: float) -> Any:
    """The one LSL stream whose name or type is ``query`` (a ``pylsl.StreamInfo``).

    ``query`` may end in ``@SOURCE_ID`` to pick one of several streams of the same name by
    its source id. A stream named ``query`` wins over streams of that type.

    Raises
    ------
    TimeoutError
        When none appears within ``timeout`` seconds.
    ValueError
        When several streams match: the message lists each (name, source_id, hostname).
    """
    pylsl = _lsl()
    query, _, source_id = query.partition("@")
    if not query or "'" in query:
        raise ValueError(f"Expected a stream name or type without quotes, got {query!r}")
    # a continuous resolver, polled: pylsl's one-shot resolve can block for seconds longer
    # than its timeout (seen here: 5.5 s for 0.5 s)
    resolver = pylsl.ContinuousResolver(pred=_predicate(query))
    end = time.monotonic() + timeout
    found = resolver.results()
    while not found and time.monotonic() < end:
        time.sleep(min(POLL_S, max(end - time.monotonic(), 0.0)))
        found = resolver.results()
    if found:
        time.sleep(SETTLE_S)
        found = resolver.results() or found
    if source_id:
        found = [info for info in found if info.source_id() == source_id]
    if not found:
        which = f" with source_id {source_id!r}" if source_id else ""
        raise TimeoutError(
            f"No LSL stream named or typed {query!r}{which} found within {timeout:g} s"
        )
    by_name = [info for info in found if info.name() == query] or found
    if len(by_name) > 1:
        listed = "; ".join(
            f"name {i.name()!r}, source_id {i.source_id()!r}, host {i.hostname()!r}"
            for i in by_name
        )
        raise ValueError(
            f"{len(by_name)} LSL streams match {query!r} ({listed}); pick one with "
            f"lsl:{query}@SOURCE_ID"
        )
    return by_name[0]


def declared_units(info: Any) -> str | None:
    """The unit the stream's channel description declares, or None.

    Read from ``<channels><channel><unit>``; every channel that declares one must declare the
    same.
    """
    channel = info.desc().child("channels").child("channel")
    units = set()
    while not channel.empty():
        unit = channel.child_value("unit")
        if unit:
            units.add(unit.strip())
        channel = channel.next_sibling()
    if len(units) > 1:
        raise ValueError(f"Expected one unit for every channel of the stream, got {sorted(units)}")
    return units.pop() if units else None


class LslSource:
    """Samples from an LSL stream, markers from an optional LSL marker stream.

    Parameters
    ----------
    query : str
        The stream's name or type (e.g. ``"mocap"`` or ``"MoCap"``); a name match wins.
    markers : str, optional
        Name or type of a string marker stream: each marker is a :class:`Marker` event (the
        service starts a new trial on it).
    reconnect_after : float
        Seconds without a sample after which the stream counts as stopped: the inlet is
        closed and the stream is looked for again (LSL itself recovers a stream that keeps
        its ``source_id``; this covers one that does not).
    """

    def __init__(
        self, query: str, *, markers: str | None = None, reconnect_after: float = 2.0
    ) -> None:
        self.query = str(query)
        self.marker_query = markers
        self.reconnect_after = check_scalar(
            reconnect_after, "reconnect_after", 0.0, strict_min=True
        )
        self.name = f"lsl:{self.query}"
        self.n_channels = 0
        self.units: str | None = None
        self.finished = False
        self.n_reconnects = 0
        self.source_id = ""
        self._inlet: Any = None
        self._marker_inlet: Any = None
        self._offset = 0.0
        self._marker_offset = 0.0
        self._uid = ""
        self._last_data = 0.0
        self._resolver: Any = None

    def connect(self, timeout: float) -> None:
        """Find the stream (and the marker stream) and open inlets; measure the clock offset.

        Raises
        ------
        TimeoutError
            No such stream within ``timeout`` seconds, or it did not answer.
        """
        self._open(resolve(self.query, timeout), max(timeout, 1.0))
        if self._resolver is None:  # watches the stream's comings and goings, never blocks
            self._resolver = _lsl().ContinuousResolver(
                pred=_predicate(self.query.partition("@")[0]), forget_after=1.0
            )

    def _open(self, info: Any, wait: float) -> None:
        """Open an inlet on ``info`` (and the marker stream's once), ``wait`` s for answers."""
        from pylsl.util import LostError
        from pylsl.util import TimeoutError as LslTimeout

        pylsl = _lsl()
        if info.channel_format() == pylsl.cf_string:
            raise ValueError(
                f"Expected a numeric LSL stream for {self.query!r}, got a string stream"
            )
        try:
            inlet = pylsl.StreamInlet(info, max_buflen=360, recover=True)
            inlet.open_stream(wait)
            units = declared_units(inlet.info(wait))
            offset = float(inlet.time_correction(wait))
            if self.marker_query is not None and self._marker_inlet is None:
                minfo = resolve(self.marker_query, wait)
                if minfo.channel_format() != pylsl.cf_string:
                    raise ValueError(f"Expected a string marker stream for {self.marker_query!r}")
                markers = pylsl.StreamInlet(minfo, recover=True)
                markers.open_stream(wait)
                self._marker_offset = float(markers.time_correction(wait))
                self._marker_inlet = markers
        except (LslTimeout, LostError) as exc:
            raise TimeoutError(
                f"{self.name} was found but did not answer within {wait:g} s"
            ) from exc
        self._inlet, self.units, self._offset = inlet, units, offset
        self.n_channels = int(info.channel_count())
        self.source_id = info.source_id()
        self._uid = info.uid()
        self._last_data = pylsl.local_clock()
        log.info(
            "connected to %s (%d channels, %g Hz, clock offset %.3g ms)",
            self.name,
            self.n_channels,
            info.nominal_srate(),
            1e3 * self._offset,
        )

    def _reconnect(self) -> None:
        """Close a lost inlet; open one on the stream once it is advertised again.

        Never blocks for long: the continuous resolver says what is there now; a stream that
        is found but does not answer is tried again on a later read.
        """
        pylsl = _lsl()
        if self._inlet is not None:
            self._inlet.close_stream()
            self._inlet = None
            log.warning("%s stopped; waiting for it to come back", self.name)
        source_id = self.query.partition("@")[2]
        found = [
            info
            for info in self._resolver.results()
            if info.uid() != self._uid and (not source_id or info.source_id() == source_id)
        ]
        if not found:
            return
        n_channels = self.n_channels
        try:
            self._open(found[0], 2.0)
        except TimeoutError:
            return
        if self.n_channels != n_channels:
            raise ValueError(
                f"{self.name} came back with {self.n_channels} channels, not {n_channels}"
            )
        self.n_reconnects += 1
        self._last_data = pylsl.local_clock()
        log.info("%s reconnected (%d reconnects so far)", self.name, self.n_reconnects)

    def clock(self) -> float:
        """The machine's LSL clock (``pylsl.local_clock``), the clock of the stamps."""
        return float(_lsl().local_clock())

    def _still_there(self) -> bool:
        """Whether the stream of the open inlet is still advertised (by its uid)."""
        return any(info.uid() == self._uid for info in self._resolver.results())

    def read(self, timeout: float) -> list[Sample | Marker]:
        """The samples and markers that arrived, in stamp order (waits at most ``timeout``)."""
        pylsl = _lsl()
        from pylsl.util import LostError

        if self._inlet is None:
            self._reconnect()
            if self._inlet is None:
                time.sleep(timeout)
                return []
        try:
            values, stamps = self._inlet.pull_chunk(timeout=timeout, min_samples=1)
        except LostError:
            self._reconnect()
            return []
        events: list[Sample | Marker] = [
            Sample(float(s) + self._offset, np.asarray(v, dtype=np.float64))
            for v, s in zip(values, stamps, strict=True)
        ]
        now = pylsl.local_clock()
        if events:
            self._last_data = now
        elif now - self._last_data > self.reconnect_after:
            if self._still_there():
                self._last_data = now  # a pause, not a lost stream: keep the inlet
            else:
                self._reconnect()
        if self._marker_inlet is not None:
            try:
                texts, mstamps = self._marker_inlet.pull_chunk(timeout=0.0)
            except LostError:
                texts, mstamps = [], []
            events += [
                Marker(float(s) + self._marker_offset, str(m[0]))
                for m, s in zip(texts, mstamps, strict=True)
            ]
            events.sort(key=lambda e: e.stamp)
        return events

    def close(self) -> None:
        """Close the inlets (idempotent)."""
        for inlet in (self._inlet, self._marker_inlet):
            if inlet is not None:
                inlet.close_stream()
        self._inlet = self._marker_inlet = self._resolver = None
