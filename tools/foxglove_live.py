"""The run's channels served live on Foxglove's WebSocket protocol (`quadsitl up --foxglove`,
`fly --realtime --foxglove`): the Foxglove app connects to ws://127.0.0.1:8765 and shows the flight as it
happens, with the same topics and schemas as the run's MCAP (tools/recorder.py feeds every message it
writes to this sink). The Foxglove SDK's own server (`foxglove.start_server`) does the protocol.
"""

from __future__ import annotations

import logging

log = logging.getLogger("quadsitl.foxglove")
DEFAULT_PORT = 8765


class LiveViewError(RuntimeError):
    """The live view cannot serve (its port is taken, or not a port)."""


def port_arg(text: str) -> int:
    """argparse type of `--foxglove PORT`: a TCP port, 1..65535."""
    import argparse

    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r} (a scenario goes before --foxglove, "
                                         f"as in `quadsitl up {text} --foxglove` or `quadsitl fly {text} --realtime --foxglove`)") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 1..65535, got {port}")
    return port


class FoxgloveLive:
    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, context=None) -> None:
        import foxglove

        self._fg = foxglove
        self.context = context if context is not None else foxglove.Context()  # this run's own channels
        try:
            self.server = foxglove.start_server(name="quadsitl", host=host, port=port, context=self.context)
        except Exception as exc:  # a port in use, mostly: said, before anything flies
            raise LiveViewError(f"--foxglove: cannot serve on {host}:{port}: {exc}") from None
        self.port = self.server.port
        self.channels: dict[str, object] = {}
        self.sent = 0
        log.info("Foxglove live view on ws://%s:%d", host, self.port)

    def __call__(self, info: tuple[str, str, str, bytes], time_ns: int, data: bytes) -> None:
        """One message the recorder wrote: (topic, message encoding, schema name, schema data), time, bytes."""
        topic, encoding, schema_name, schema = info
        ch = self.channels.get(topic)
        if ch is None:
            fg = self._fg
            sch = fg.Schema(name=schema_name, encoding="jsonschema" if encoding == "json" else encoding, data=schema)
            ch = self.channels[topic] = fg.Channel(topic, schema=sch, message_encoding=encoding, context=self.context)
        ch.log(data, log_time=time_ns)
        self.sent += 1

    def close(self) -> None:
        self.server.stop()
