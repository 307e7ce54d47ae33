"""The recorder: every sample that crosses Zenoh, written to MCAP for Foxglove and replay.

Subscribes (through its node, bound later): ``eaog/**``; requests and replies travel as
``…/req`` and ``…/rep`` samples, so the recorder sees them too. Publishes and serves nothing.
The core here (``mcap_log``) never imports zenoh.
"""

from eaog.services.recorder.mcap_log import (
    ChannelInfo,
    DecodedMessage,
    DecodedRecording,
    McapRecorder,
    RecordedMessage,
    Recording,
    decode_messages,
    read_recording,
    recover,
    summarise,
)

__all__ = [
    "ChannelInfo",
    "DecodedMessage",
    "DecodedRecording",
    "McapRecorder",
    "RecordedMessage",
    "Recording",
    "decode_messages",
    "read_recording",
    "recover",
    "summarise",
]
