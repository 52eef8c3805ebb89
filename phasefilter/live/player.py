"""A simulated motion-capture stream: a recorded session played into an LSL outlet.

:class:`LslPlayer` pushes a session's samples into an LSL outlet at their real pace (each
stamped with the LSL clock when it is pushed), optionally after a rest period and in a
loop, with a marker stream that announces each new trial. It is how ``phasefilter stream``
gives the service something to serve without hardware, and what the live tests and
``experiments/bench_serve.py`` drive it with.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.validation import check_float_array, check_scalar
from phasefilter.live.sources import _lsl


class LslPlayer:
    """Play samples into an LSL stream at their real rate.

    Parameters
    ----------
    t : array_like, shape (n_samples,)
        Sample times (s, increasing).
    y : array_like, shape (n_samples, n_channels)
        Samples (NaN = occluded).
    name : str
        The stream's name (its type is ``stream_type``).
    rest : float
        Seconds of the first sample held still before the movement (a person at rest).
    rate : float
        The outlet's nominal rate (Hz); only advertised.
    markers : str, optional
        Name of a marker stream to create; ``"reset"`` is sent just before the sample at each
        of ``trial_starts`` in every loop.
    trial_starts : sequence of float, optional
        Times (the clock of ``t``) at which trials start; default: the first sample only.
    source_id : str, optional
        LSL source id (lets LSL recover the stream for an inlet after a restart).
    unit : str, optional
        Unit declared in the channel description (e.g. ``"m"``).
    """

    def __init__(
        self,
        t: ArrayLike,
        y: ArrayLike,
        name: str = "phasefilter-mocap",
        *,
        rest: float = 0.0,
        rate: float = 0.0,
        stream_type: str = "MoCap",
        markers: str | None = None,
        source_id: str = "",
        unit: str | None = None,
        trial_starts: ArrayLike | None = None,
    ) -> None:
        t = check_float_array(t, "t", ndim=1)
        y = check_float_array(y, "y", ndim=2, allow_nan=True)
        if y.shape[0] != t.shape[0] or t.size == 0:
            raise ValueError(f"Expected y with {t.shape[0]} (> 0) rows to match t, got {y.shape}")
        rest = check_scalar(rest, "rest", minimum=0.0)
        period = float(np.median(np.diff(t))) if t.size > 1 else 0.01
        n_rest = int(round(rest / period)) if rest > 0 else 0
        self.t = np.concatenate([np.arange(n_rest) * period, t - t[0] + n_rest * period])
        self.y = np.concatenate([np.repeat(y[:1], n_rest, axis=0), y])
        self.name, self.n_rest = name, n_rest
        starts = (
            [t[0]]
            if trial_starts is None
            else check_float_array(trial_starts, "trial_starts", ndim=1)
        )
        # the sample index each trial starts at (after the rest that precedes the recording)
        self._trial_index = {0} | {n_rest + int(np.searchsorted(t, s)) for s in starts if s > t[0]}
        pylsl = _lsl()
        info = pylsl.StreamInfo(
            name, stream_type, y.shape[1], float(rate), pylsl.cf_double64, source_id
        )
        if unit is not None:
            channels = info.desc().append_child("channels")
            for i in range(y.shape[1]):
                channel = channels.append_child("channel")
                channel.append_child_value("label", f"human_{i}")
                channel.append_child_value("unit", unit)
        self._outlet = pylsl.StreamOutlet(info)
        self._markers = None
        if markers is not None:
            minfo = pylsl.StreamInfo(markers, "Markers", 1, 0.0, pylsl.cf_string, f"{markers}-m")
            self._markers = pylsl.StreamOutlet(minfo)
        self.stamps: list[float] = []  # the LSL stamp of every pushed sample
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def wait_for_consumers(self, timeout: float = 10.0) -> bool:
        """Block until an inlet is connected (and the marker stream's too); whether one is."""
        ok = self._outlet.wait_for_consumers(timeout)
        if ok and self._markers is not None:
            ok = self._markers.wait_for_consumers(timeout)
        return bool(ok)

    def play(self, loops: int = 1, pause: float = 1.0) -> None:
        """Push every sample at its time (blocking).

        ``loops`` times, ``pause`` s apart (0 loops: until :meth:`stop`).
        """
        pylsl = _lsl()
        loop = 0
        while not self._stop.is_set() and (loops == 0 or loop < loops):
            start = time.perf_counter()
            for j, (tj, yj) in enumerate(zip(self.t, self.y, strict=True)):
                wait = start + tj - time.perf_counter()
                if wait > 0 and self._stop.wait(wait):
                    return
                stamp = pylsl.local_clock()
                if self._markers is not None and j in self._trial_index:
                    self._markers.push_sample(["reset"], stamp - 1e-6)
                self._outlet.push_sample(yj.tolist(), stamp)
                self.stamps.append(stamp)
            loop += 1
            if self._stop.wait(pause):
                return

    def start(self, **kwargs: Any) -> LslPlayer:
        """:meth:`play` in a background thread; returns self."""
        self._thread = threading.Thread(target=self.play, kwargs=kwargs, daemon=True)
        self._thread.start()
        return self

    def cancel(self) -> None:
        """Ask :meth:`play` to end after the current sample (signal-safe; does not wait)."""
        self._stop.set()

    @property
    def running(self) -> bool:
        """Whether a background :meth:`play` is still going."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        """End :meth:`play` (waits for its thread) and close the outlets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._outlet = self._markers = None

    def join(self, timeout: float | None = None) -> None:
        """Wait for the background :meth:`play` to finish."""
        if self._thread is not None:
            self._thread.join(timeout)
