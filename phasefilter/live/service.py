"""The live loop: source -> onset -> online filter -> sinks, one output per input sample.

:class:`Service` reads events from a :class:`~phasefilter.live.sources.Source`, keeps one
trial at a time (a marker or :meth:`Service.reset` starts the next), finds the trial's onset
(the person starts at rest; :class:`phasefilter.OnsetDetector`, or the first sample with
``onset="first"``), feeds ``t = stamp - onset`` to an :class:`phasefilter.OnlineFilter`, predicts
the robot command over a short horizon, and hands every sink one
:class:`~phasefilter.live.messages.Output` per sample, in input order. Nothing is dropped:
a service slower than the stream processes the backlog in order and says how far behind it
is (``Output.lag``, the statistics, a log line); a sample the filter refuses is passed on as
``"rejected"`` with its reason. A stopped stream is waited for (the source reconnects) and
the gap is the filter's to bridge with its prior. SIGINT and SIGTERM stop the loop between
two samples, and every sink is closed however the loop ends.

Bad input never stops the service: a sample whose stamp is not a number, or repeats the
previous one (a frozen clock), or whose values are infinite, is rejected before the onset
detector or the filter sees it (counted; logged once per kind), and still gets its output. A
clock that jumps back, or forward by more than ``max_gap`` (far longer than a trial could
pause), ends the trial and starts a new one, with a warning. The lag statistics are kept in
a fixed-size histogram, so memory stays flat over a day.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_float_array, check_scalar
from phasefilter.inference.online import OnlineFilter
from phasefilter.inference.protocol import DEFAULT_METHOD
from phasefilter.live.messages import Header, Marker, Output, Sample, task_table
from phasefilter.live.sinks import Sink
from phasefilter.live.sources import POLL_S, Source
from phasefilter.model.onset import (
    DEFAULT_THRESHOLD_FRACTION,
    OnsetDetector,
    noise_robust_threshold,
)
from phasefilter.training.models import TaskLibrary

log = logging.getLogger("phasefilter.live")

#: Seconds after each sample at which the robot command is predicted (10 steps of 20 ms).
DEFAULT_HORIZON = tuple(0.02 * np.arange(1, 11))
#: A lag beyond this (s) is logged (at most every LAG_LOG_EVERY seconds).
DEFAULT_LAG_WARNING = 0.25
LAG_LOG_EVERY = 5.0
#: A marker stamped up to this long (s) after a trial's first sample marks that trial's start
#: (marker and sample streams have clock offsets of their own, measured separately).
MARKER_SLACK = 0.005
#: Default ``max_gap``: this many times the longest task's nominal duration, and at least
#: MIN_MAX_GAP seconds. A gap longer than that between two samples is a clock that jumped.
MAX_GAP_DURATIONS = 3.0
MIN_MAX_GAP = 10.0


class _Interrupted(Exception):
    """Raised by the signal handler to leave a blocking wait for the stream."""


class LagHistogram:
    """Lags (s) in log-spaced bins from 1 us to 1000 s: percentiles in bounded memory.

    The median and p99 are read to the bin's resolution (0.5 %); the count and maximum are
    exact. Lags below 1 us fall in the first bin, above 1000 s in the last.
    """

    LOW, HIGH, BINS = 1e-6, 1e3, 4000

    def __init__(self) -> None:
        self.counts = np.zeros(self.BINS, dtype=np.int64)
        self.n = 0
        self.max = -np.inf
        self._scale = self.BINS / np.log(self.HIGH / self.LOW)

    def add(self, lag: float) -> None:
        """Count one lag (a NaN is not counted)."""
        if not np.isfinite(lag):
            return
        k = int(np.log(max(lag, self.LOW) / self.LOW) * self._scale)
        self.counts[min(max(k, 0), self.BINS - 1)] += 1
        self.n += 1
        self.max = max(self.max, lag)

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0-100), the geometric centre of its bin; NaN if empty."""
        if self.n == 0:
            return float("nan")
        k = int(np.searchsorted(np.cumsum(self.counts), q / 100.0 * self.n, side="left"))
        k = min(k, self.BINS - 1)
        return float(min(self.LOW * np.exp((k + 0.5) / self._scale), self.max))


def default_onset_threshold(library: TaskLibrary) -> float:
    """Default onset threshold of ``library`` (DoF units).

    The threshold its demonstrations were trimmed with (``TaskLibrary.fit(...,
    trim_onset=True)`` keeps it in ``info["onset_threshold"]``): the same rule at training and
    at run time. Otherwise (a warning says the onset will be found late)
    ``DEFAULT_THRESHOLD_FRACTION`` times the smallest task's motion spread (the root mean
    square over human DoFs of the std of its prior mean trajectory over phase), raised above
    the sensor noise (:func:`phasefilter.model.onset.noise_robust_threshold`) so that jitter
    at rest does not start a trial.
    """
    trained = [library[name].info.get("onset_threshold") for name in library.names]
    if all(value is not None for value in trained):
        return float(max(trained))
    warnings.warn(
        "The library was fitted on untrimmed demonstrations (phase 0 where each recording "
        "starts), so a detected onset comes late; fit it with trim_onset=True (phasefilter "
        "train --trim-onset) or serve with onset='first'",
        UserWarning,
        stacklevel=3,
    )
    z = np.linspace(0.0, 1.0, 51)
    spreads, noise = [], []
    for name in library.names:
        model = library[name]
        spreads.append(np.sqrt(np.mean(model.predict_phase(z).human.mean.var(axis=0))))
        noise.append(np.sqrt(model.noise_var[: model.n_human]))
    return noise_robust_threshold(
        DEFAULT_THRESHOLD_FRACTION * max(min(spreads), 1e-12), np.max(noise, axis=0)
    )


#: Where a sample's time goes, as :class:`ServiceStats` reports it: ``waiting`` from its
#: stamp to the start of its processing (the transport, and any samples queued before it),
#: ``filter`` the estimator's update, ``answer`` the robot command and the task table, and
#: ``sinks`` the writes (after the lag is taken).
STAGES = ("waiting", "filter", "answer", "sinks")


@dataclass(frozen=True)
class ServiceStats:
    """What a run of the service did.

    Attributes
    ----------
    n_samples : int
        Samples received (each gave one output).
    n_filtered, n_rest, n_rejected : int
        Of those: taken by the filter, before a trial's onset, refused by the filter.
    n_skipped : int
        Answered without filtering because the service ran ``max_lag`` behind.
    n_markers, n_trials, n_reconnects : int
    lag_median, lag_p99, lag_max : float
        Seconds from a sample's stamp to the end of its processing (median and p99 to 0.5 %,
        from :class:`LagHistogram`).
    duration : float
        Seconds the loop ran.
    n_clock_jumps : int
        Times the stream's clock jumped (each started a new trial).
    stages : dict of str to (float, float)
        Per stage of :data:`STAGES`, the median and p99 seconds a sample spent in it (the
        filter's over the samples it filtered).
    """

    n_samples: int
    n_filtered: int
    n_rest: int
    n_rejected: int
    n_markers: int
    n_trials: int
    n_reconnects: int
    lag_median: float
    lag_p99: float
    lag_max: float
    duration: float
    n_clock_jumps: int = 0
    n_skipped: int = 0
    stages: dict = field(default_factory=dict)

    def __str__(self) -> str:
        skipped = f", {self.n_skipped} skipped (max_lag)" if self.n_skipped else ""
        jumps = f", {self.n_clock_jumps} clock jump(s)" if self.n_clock_jumps else ""
        timed = [
            f"{name} {1e3 * med:.2f} / {1e3 * p99:.2f}"
            for name, (med, p99) in self.stages.items()
            if np.isfinite(med)
        ]
        stages = f"; per sample, median / p99 ms: {', '.join(timed)}" if timed else ""
        return (
            f"{self.n_samples} samples ({self.n_filtered} filtered, {self.n_rest} at rest, "
            f"{self.n_rejected} rejected{skipped}) in {self.n_trials} trial(s){jumps} over "
            f"{self.duration:.1f} s; lag median {1e3 * self.lag_median:.2f} ms, p99 "
            f"{1e3 * self.lag_p99:.2f} ms, max {1e3 * self.lag_max:.2f} ms; "
            f"{self.n_reconnects} reconnects{stages}"
        )


class Service:
    """Run the online filter on a live source and publish to sinks.

    Parameters
    ----------
    library : TaskLibrary
    source : Source
        E.g. :class:`~phasefilter.live.sources.LslSource` or
        :class:`~phasefilter.live.sources.ArraySource`.
    sinks : sequence of Sink
        E.g. :class:`~phasefilter.live.sinks.LslSink`, ``FoxgloveSink``, ``McapSink``,
        ``RecorderSink``, ``CollectSink``.
    method : str
        The estimator (:func:`phasefilter.inference.estimator_names`).
    onset : {"detect", "first"}
        ``"detect"``: ``t = 0`` at the sample that moved ``onset_threshold`` from the
        trial's rest pose (samples before it are outputs with status ``"rest"`` and the prior
        belief). ``"first"``: at the trial's first sample (the clock starts with the movement).
    onset_threshold : float, optional
        DoF units; default :func:`default_onset_threshold` of the library.
    horizon : array_like, shape (n_steps,)
        Seconds after each sample at which to predict the robot command, increasing, > 0.
    reset_markers : sequence of str, optional
        Marker texts that start a new trial (with the next sample read after the marker;
        marker and samples travel separately, so a sample or two stamped after the marker may
        still fall into the old trial); default: every marker.
    units : str, optional
        The unit the library's human DoFs are in (e.g. ``"m"``): a stream that declares
        another unit is refused at connect. Default: not checked (the filter still warns
        about values far outside every demonstrated range).
    lag_warning : float
        Seconds behind the stream beyond which a log line says so.
    max_gap : float, optional
        Seconds between two samples beyond which the clock is taken to have jumped (the trial
        ends and a new one starts, with a warning). Default :data:`MAX_GAP_DURATIONS` times
        the longest task's nominal duration, at least :data:`MIN_MAX_GAP`.
    max_lag : float, optional
        Seconds behind the stream beyond which a sample is not filtered but answered with
        the latest belief (status ``"skipped"``, counted, logged once), so a stream faster
        than the service keeps a bounded lag. Default: every sample is filtered, in order,
        and a growing lag is reported.
    obs_noise, **options
        As for :class:`phasefilter.OnlineFilter`.
    """

    def __init__(
        self,
        library: TaskLibrary,
        source: Source,
        sinks: Any = (),
        *,
        method: str = DEFAULT_METHOD,
        onset: str = "detect",
        onset_threshold: float | None = None,
        horizon: ArrayLike = DEFAULT_HORIZON,
        reset_markers: Any = None,
        units: str | None = None,
        lag_warning: float = DEFAULT_LAG_WARNING,
        max_gap: float | None = None,
        max_lag: float | None = None,
        obs_noise: Any = None,
        **options: Any,
    ) -> None:
        if not isinstance(library, TaskLibrary):
            raise TypeError(f"Expected library as a TaskLibrary, got {type(library).__name__}")
        if not isinstance(source, Source):
            raise TypeError(
                f"Expected source with name, n_channels, finished, units, clock, connect, read "
                f"and close (phasefilter.live.Source), got {type(source).__name__}"
            )
        self.sinks = tuple(sinks)
        for sink in self.sinks:
            if not isinstance(sink, Sink):
                raise TypeError(
                    f"Expected sinks with open, write and close (phasefilter.live.Sink), got "
                    f"{type(sink).__name__}"
                )
        if onset not in ("detect", "first"):
            raise ValueError(f"Expected onset 'detect' or 'first', got {onset!r}")
        self.library, self.source, self.onset = library, source, onset
        self.horizon = check_float_array(horizon, "horizon", ndim=1)
        if self.horizon.size == 0 or self.horizon[0] <= 0 or np.any(np.diff(self.horizon) <= 0):
            raise ValueError(
                f"Expected horizon as increasing seconds > 0, got {self.horizon.tolist()}"
            )
        if onset_threshold is not None:
            self.threshold = check_scalar(onset_threshold, "onset_threshold", 0.0, strict_min=True)
        else:  # onset="first" needs none (and its library need not be trimmed)
            self.threshold = default_onset_threshold(library) if onset == "detect" else np.nan
        self.reset_markers = None if reset_markers is None else {str(m) for m in reset_markers}
        self.units = units
        self.lag_warning = check_scalar(lag_warning, "lag_warning", 0.0, strict_min=True)
        longest = max(library[name].duration for name in library.names)
        self.max_gap = (
            max(MIN_MAX_GAP, MAX_GAP_DURATIONS * longest)
            if max_gap is None
            else check_scalar(max_gap, "max_gap", 0.0, strict_min=True)
        )
        self.max_lag = (
            None if max_lag is None else check_scalar(max_lag, "max_lag", 0.0, strict_min=True)
        )
        self.max_lag_s = np.inf if self.max_lag is None else self.max_lag
        self.filter = OnlineFilter(library, method, obs_noise=obs_noise, **options)
        self.n_robot = library[library.names[0]].n_robot
        self._stop = threading.Event()
        self._connecting = False
        self._reset_requested = threading.Event()
        self._trial = 0
        self._n_samples = 0
        self._lags = LagHistogram()
        self._stages = {name: LagHistogram() for name in STAGES}
        self._counts = dict.fromkeys(
            ("filtered", "rest", "rejected", "skipped", "markers", "jumps"), 0
        )
        self._logged_kinds: set[str] = set()
        self._last_lag_log = -np.inf

    def __repr__(self) -> str:
        return (
            f"Service({self.source.name!r} -> {self.filter.method!r} -> "
            f"{[type(s).__name__ for s in self.sinks]}, trial={self._trial})"
        )

    # -------------------------------------------------------------- control
    def stop(self) -> None:
        """Ask the loop to end after the sample it is on (thread- and signal-safe)."""
        self._stop.set()

    def reset(self) -> None:
        """Start a new trial with the next sample (thread-safe)."""
        self._reset_requested.set()

    @property
    def header(self) -> Header:
        """What the sinks are told before the first output."""
        return Header(
            names=self.library.names,
            n_human=self.library.n_human,
            n_robot=self.n_robot,
            horizon=self.horizon,
            method=self.filter.method,
            source=self.source.name,
        )

    # ------------------------------------------------------------------ run
    def run(
        self,
        duration: float | None = None,
        max_samples: int | None = None,
        *,
        connect_timeout: float = 10.0,
        handle_signals: bool = False,
    ) -> ServiceStats:
        """Serve until :meth:`stop`, a signal, the source's end, ``duration`` s or ``max_samples``.

        Parameters
        ----------
        duration : float, optional
            Seconds to run (after connecting).
        max_samples : int, optional
        connect_timeout : float
            Seconds to wait for the source at start.
        handle_signals : bool
            Turn SIGINT and SIGTERM into :meth:`stop` while running (main thread only).

        Raises
        ------
        ValueError
            A source whose channel count (or declared unit) does not match the library.
        TimeoutError
            No source within ``connect_timeout``.
        """
        previous = self._install_signals() if handle_signals else None
        start = time.monotonic()
        self._connecting = True
        try:
            self._warm_up()
            self.source.connect(connect_timeout)
        except _Interrupted:  # a signal while waiting for the stream: the same clean stop
            self.source.close()
            self._restore_signals(previous)
            log.info("stopped before %s was connected", self.source.name)
            return self.stats(time.monotonic() - start)
        except BaseException:
            self._restore_signals(previous)
            raise
        finally:
            self._connecting = False
        try:
            self._check_source()
        except BaseException:
            self._restore_signals(previous)
            raise
        opened: list[Sink] = []
        try:
            header = self.header
            for sink in self.sinks:
                sink.open(header)
                opened.append(sink)
            self._new_trial()
            while not self._stop.is_set():
                if duration is not None and time.monotonic() - start >= duration:
                    break
                if max_samples is not None and self._n_samples >= max_samples:
                    break
                if self.source.finished:
                    break
                for event in self.source.read(POLL_S):
                    if isinstance(event, Marker):
                        self._on_marker(event)
                    else:
                        self._on_sample(event)
        finally:
            self._summarise_trial()
            self._close(opened)
            self._restore_signals(previous)
        return self.stats(time.monotonic() - start)

    @staticmethod
    def _restore_signals(previous: dict[int, Any] | None) -> None:
        for sig, handler in (previous or {}).items():
            signal.signal(sig, handler)

    def _warm_up(self) -> None:
        """Run one update, belief and prediction on a scratch filter.

        Imports and compiled kernels then load now, not at the first sample of the first trial.
        """
        scratch = OnlineFilter(self.library, self.filter.method)
        model = self.library[self.library.names[0]]
        y0 = model.predict_phase(np.array([0.0])).human.mean[0]
        scratch.update(0.0, y0)
        task_table(scratch.belief)
        scratch.predict_robot_mean(self.horizon)

    def _check_source(self) -> None:
        """One-line errors for a stream that cannot be the library's human DoFs."""
        n, p = self.source.n_channels, self.library.n_human
        if n != p:
            self.source.close()
            raise ValueError(
                f"{self.source.name} has {n} channels; the library expects {p} human DoFs "
                f"({', '.join(self.library.names)})"
            )
        declared = self.source.units
        if self.units is not None and declared is not None and declared != self.units:
            self.source.close()
            raise ValueError(
                f"{self.source.name} declares its channels in {declared!r}; the library's "
                f"human DoFs are in {self.units!r}"
            )

    def _install_signals(self) -> dict[int, Any] | None:
        if threading.current_thread() is not threading.main_thread():
            return None
        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, self._on_signal)
        return previous

    def _on_signal(self, *_: Any) -> None:
        """SIGINT / SIGTERM: stop after this sample, or at once while warming up or waiting."""
        self.stop()
        if self._connecting:
            raise _Interrupted

    def _close(self, opened: list[Sink]) -> None:
        """Close every opened sink and the source; the first failure is raised after all."""
        failure: BaseException | None = None
        for sink in opened:
            try:
                sink.close()
            except Exception as exc:
                log.error("closing %s failed: %s", type(sink).__name__, exc)
                failure = failure or exc
        self.source.close()
        if failure is not None:
            raise failure

    # --------------------------------------------------------------- trials
    def _summarise_trial(self) -> None:
        """One log line on the trial that ends: what the filter made of it."""
        belief = self.filter.belief
        if belief.n_samples == 0:
            return
        task = belief.task
        log.info(
            "trial %d: %s (p = %.2f), phase %.2f, alpha %.3f +- %.3f after %d samples",
            self._trial,
            task,
            belief.probabilities[task],
            belief.phase().value,
            belief.alpha[task].value,
            belief.alpha[task].std,
            belief.n_samples,
        )

    def _new_trial(self) -> None:
        self._summarise_trial()
        self._reset_requested.clear()
        self.filter.reset()
        self._trial += 1
        self._trial_samples = 0
        self._trial_start = -np.inf
        self._last_stamp: float | None = None
        self._last_answer: tuple[FloatArray, FloatArray] | None = None
        self._onset_stamp: float | None = None
        self._replay: list[tuple[float, FloatArray]] = []
        self._detector = OnsetDetector(self.threshold) if self.onset == "detect" else None
        self._rest_robot = self.filter.predict_robot_mean(self.horizon)
        self._rest_table = task_table(self.filter.belief)
        if self._trial > 1:
            log.info("trial %d starts", self._trial)

    def _on_marker(self, marker: Marker) -> None:
        self._counts["markers"] += 1
        if self._trial_samples and marker.stamp <= self._trial_start + MARKER_SLACK:
            # the marker of this trial's start, read after its first samples (marker and
            # samples travel separately): it starts nothing new
            return
        if self.reset_markers is None or marker.text in self.reset_markers:
            log.info("marker %r at %.3f: a new trial", marker.text, marker.stamp)
            self._reset_requested.set()

    def _log_once(self, kind: str, message: str, *args: Any) -> None:
        """A warning the first time a kind of bad input is met (every one is counted)."""
        if kind not in self._logged_kinds:
            self._logged_kinds.add(kind)
            log.warning(message + " (logged once; every such sample is counted)", *args)

    def _bad_sample(self, stamp: float, y: FloatArray) -> tuple[str, str] | None:
        """(kind, reason) of a sample no trial can take as it is, else None."""
        if not np.isfinite(stamp):
            return "stamp", f"stamp {stamp!r} is not a finite number"
        if np.isinf(y).any():
            return "values", "a value is infinite (NaN marks an occluded channel)"
        if self._last_stamp is not None and stamp == self._last_stamp:
            return "frozen", f"stamp {stamp!r} repeats the previous sample's (a frozen clock?)"
        return None

    def _check_clock(self, stamp: float) -> None:
        """A clock that jumped back, or forward beyond ``max_gap``: a new trial, warned."""
        last = self._last_stamp
        if last is None or last < stamp <= last + self.max_gap:
            return
        self._counts["jumps"] += 1
        log.warning(
            "the stream's clock jumped %s by %.3f s (%.3f -> %.3f): trial %d ends, a new one "
            "starts",
            "back" if stamp < last else "forward",
            abs(stamp - last),
            last,
            stamp,
            self._trial,
        )
        self._new_trial()

    def _on_sample(self, sample: Sample) -> None:
        self._stages["waiting"].add(self.source.clock() - sample.stamp)
        if self._reset_requested.is_set():
            if self._trial_samples:
                self._new_trial()
            else:  # a reset before the trial's first sample: this trial is the new one
                self._reset_requested.clear()
        y = np.asarray(sample.values, dtype=np.float64)
        bad = self._bad_sample(sample.stamp, y)
        if bad is None:
            self._check_clock(sample.stamp)
            self._last_stamp = sample.stamp
        if not self._trial_samples and bad is None:
            self._trial_start = sample.stamp
        self._trial_samples += 1
        status, reason, t = "rest", "", float("nan")
        if bad is not None:
            kind, reason = bad
            status = "rejected"
            self._log_once(kind, "sample at %r rejected: %s", sample.stamp, reason)
        elif self._onset_stamp is None:
            if self._detector is None:
                self._onset_stamp = sample.stamp
            else:
                try:
                    found = self._detector.update(sample.stamp, y)
                except (ValueError, TypeError) as exc:
                    found, status, reason = None, "rejected", str(exc)
                if found is not None:
                    self._onset_stamp = found
                    # the run's earlier samples, answered at rest while it was confirmed
                    self._replay = list(self._detector.pending[:-1])
        behind = self.source.clock() - sample.stamp if self.max_lag is not None else 0.0
        if self._onset_stamp is not None and status != "rejected" and behind > self.max_lag_s:
            # an explicit max_lag: a sample this far behind is answered with the latest
            # belief and not filtered, so the service catches up with the stream
            t = sample.stamp - self._onset_stamp
            status, reason = "skipped", f"{behind:.3f} s behind the stream (max_lag)"
            self._log_once(
                "skipped", "running %.3f s behind the stream: skipping samples (max_lag)", behind
            )
        elif self._onset_stamp is not None and status != "rejected":
            t = sample.stamp - self._onset_stamp
            began = time.perf_counter()
            try:
                while self._replay:
                    stamp, values = self._replay.pop(0)
                    self.filter.update(stamp - self._onset_stamp, values)
                self.filter.update(t, y)
                status = "filtered"
            except (ValueError, TypeError) as exc:
                status, reason = "rejected", str(exc).splitlines()[0]
            self._stages["filter"].add(time.perf_counter() - began)
        if status == "rejected" and bad is None:
            self._log_once(
                "filter: " + reason.split(":")[0][:60],
                "sample at %r rejected: %s",
                sample.stamp,
                reason,
            )
        self._counts[status] += 1
        if status == "rest" or self._onset_stamp is None:
            robot, table = self._rest_robot, self._rest_table
        elif status == "skipped" and self._last_answer is not None:
            robot, table = self._last_answer
        else:
            began = time.perf_counter()
            robot = self.filter.predict_robot_mean(max(t, 0.0) + self.horizon)
            table = task_table(self.filter.belief)
            self._stages["answer"].add(time.perf_counter() - began)
        now = self.source.clock()
        lag = now - sample.stamp if np.isfinite(sample.stamp) else float("nan")
        out = Output(
            stamp=sample.stamp,
            t=t,
            trial=self._trial,
            status=status,
            y=y,
            belief=self.filter.belief,
            robot=robot,
            lag=lag,
            table=table,
            reason=reason,
            received=now,
        )
        if status == "filtered":
            self._last_answer = (robot, table)
        began = time.perf_counter()
        for sink in self.sinks:
            sink.write(out)
        self._stages["sinks"].add(time.perf_counter() - began)
        self._n_samples += 1
        self._lags.add(lag)
        self._report_lag(lag)

    def _report_lag(self, lag: float) -> None:
        if lag > self.lag_warning:
            now = time.monotonic()
            if now - self._last_lag_log > LAG_LOG_EVERY:
                self._last_lag_log = now
                log.warning(
                    "running %.3f s behind the stream (every sample is processed, in order)", lag
                )

    # ---------------------------------------------------------------- stats
    def stats(self, duration: float = float("nan")) -> ServiceStats:
        """Counts and lag percentiles so far."""
        lags = self._lags
        return ServiceStats(
            n_samples=self._n_samples,
            n_filtered=self._counts["filtered"],
            n_rest=self._counts["rest"],
            n_rejected=self._counts["rejected"],
            n_markers=self._counts["markers"],
            n_trials=self._trial,
            n_reconnects=int(getattr(self.source, "n_reconnects", 0)),
            lag_median=lags.percentile(50.0),
            lag_p99=lags.percentile(99.0),
            lag_max=float(lags.max) if lags.n else float("nan"),
            duration=float(duration),
            n_clock_jumps=self._counts["jumps"],
            n_skipped=self._counts["skipped"],
            stages={
                name: (h.percentile(50.0), h.percentile(99.0)) for name, h in self._stages.items()
            },
        )
