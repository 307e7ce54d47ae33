"""The recorder: every sample that crosses the network, written to MCAP for Foxglove and replay.

Subscribes (through its node): ``eaog/**``; requests and replies travel as ``…/req`` and
``…/rep`` samples, so the recorder sees them too. Publishes and serves nothing but its stats.
Writing (``mcap_log``) and reading (``recording``) never import zenoh.
"""

from eaog.services.recorder.mcap_log import McapRecorder
from eaog.services.recorder.recording import (
    ChannelInfo,
    DecodedMessage,
    EaogDecoders,
    RecordedMessage,
    Recording,
    open_recording,
    recover,
    summarise,
)

__all__ = [
    "ChannelInfo",
    "DecodedMessage",
    "EaogDecoders",
    "McapRecorder",
    "RecordedMessage",
    "Recording",
    "open_recording",
    "recover",
    "summarise",
]
