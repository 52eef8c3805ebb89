"""The live service: a motion-capture stream in, beliefs and robot commands out.

``phasefilter serve`` and :class:`Service` connect a :class:`Source` (an LSL inlet,
:class:`LslSource`; recorded samples, :class:`ArraySource`) through the online filter to
:class:`Sink` s (LSL outlets, a Foxglove WebSocket server, an MCAP file, a crash-safe
recording). LSL and Foxglove need the ``live`` extra (``pip install "phasefilter[live]"``:
``pylsl``, ``foxglove-sdk``); they are imported only when used.
"""

from phasefilter.live.messages import Header, Marker, Output, Sample, belief_channels
from phasefilter.live.player import LslPlayer
from phasefilter.live.service import DEFAULT_HORIZON, Service, ServiceStats
from phasefilter.live.sinks import (
    CollectSink,
    FoxgloveSink,
    LslSink,
    McapSink,
    RecorderSink,
    Sink,
)
from phasefilter.live.sources import ArraySource, LslSource, Source

__all__ = [
    "DEFAULT_HORIZON",
    "ArraySource",
    "CollectSink",
    "FoxgloveSink",
    "Header",
    "LslPlayer",
    "LslSink",
    "LslSource",
    "Marker",
    "McapSink",
    "Output",
    "RecorderSink",
    "Sample",
    "Service",
    "ServiceStats",
    "Sink",
    "Source",
    "belief_channels",
]
