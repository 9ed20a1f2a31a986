"""A run served live to Foxglove (``mavhealth listen --foxglove [HOST:PORT]``): mavhealth's own channels
— ``/mavhealth/loe`` (LOE and σ per motor, gate, basis, ...), ``/mavhealth/state`` and
``/mavhealth/alert`` (``foxglove.Log``) — with the schemas and the very bytes the MCAP file gets
(:class:`~mavhealth.sinks.mcap.encode.EventEncoder`), on the Foxglove SDK's WebSocket server (PyPI
``foxglove-sdk``: the ``foxglove`` extra). The shipped layout (:mod:`mavhealth.layouts`) works on both.

- :class:`FoxgloveServer` starts the server at once (loopback ``127.0.0.1:8765`` by default), so that a
  port in use is one clear line before the run starts, not at its first estimate; Foxglove can connect
  before the vehicle is known and sees the channels once it is.
- :class:`FoxgloveLiveSink` is the run's sink (made by :func:`mavhealth.sinks.run_sinks` when the
  vehicle's motor count is known): ``estimate`` / ``alert`` / ``notice`` publish, ``close`` unadvertises
  the channels and stops the server. A server whose run never made its sink is stopped when it is
  garbage collected, at the latest at exit.

Times: a message's log time (the WebSocket message's timestamp, which Foxglove plots against) is the
vehicle's boot time, as in the MCAP; the input messages (``/mavlink/...``) are not served. What
Foxglove speaks: the Foxglove WebSocket protocol, subprotocol ``foxglove.sdk.v1`` (the SDK's name for
what was ``foxglove.websocket.v1``; Foxglove's app connects with "Open connection → Foxglove
WebSocket", ``ws://127.0.0.1:8765``).

The SDK (a 50 MB compiled extension) is imported here only when a server is started: importing this
module, or running without ``--foxglove``, does not load it.
"""

from __future__ import annotations

import json
import logging
import weakref

from mavhealth.errors import OutputError, UsageError
from mavhealth.events import Alert, Estimate, Notice
from mavhealth.sinks.closing import ClosedOnExit
from mavhealth.sinks.mcap.encode import EventEncoder
from mavhealth.sinks.mcap.sanitise import Counts, McapLimits
from mavhealth.sinks.mcap.schemas import ALERT_TOPIC, FOXGLOVE_LOG_SCHEMA, LOE_TOPIC, STATE_TOPIC

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"  # loopback: serving the flight beyond this machine is asked for by name
DEFAULT_PORT = 8765  # Foxglove's default for a WebSocket connection
DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
SERVER_NAME = "mavhealth"
SUBPROTOCOL = "foxglove.sdk.v1"


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8765`` for IPv6), ``:PORT`` or ``PORT`` (host 127.0.0.1) → (host, port);
    port 0 is any free port. A :class:`~mavhealth.errors.UsageError` naming ``--foxglove`` otherwise."""
    raw = str(text).strip()
    host, sep, port_text = raw.rpartition(":")
    if not sep:
        host, port_text = "", raw
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535 or (sep and ":" in host and not raw.startswith("[")):
        raise UsageError(f"--foxglove: expected HOST:PORT (e.g. {DEFAULT_ADDRESS}; a port 0..65535), "
                         f"got {text!r}")
    return host or DEFAULT_HOST, port


def _sdk():
    try:
        import foxglove  # the SDK: only when a server is asked for (see the module doc)
    except ImportError as exc:
        raise UsageError("--foxglove needs the Foxglove SDK (PyPI foxglove-sdk): pip install "
                         f"'mavhealth[foxglove]' ({exc})") from None
    return foxglove


def _reason(exc: BaseException) -> str:
    return str(exc).removeprefix("FoxgloveError: ")


class FoxgloveServer:
    """The Foxglove SDK's WebSocket server on ``host``:``port`` (port 0: a free one; :attr:`port` says
    which), started here, with a context of its own (nothing else logged in the process reaches it).

    A port that cannot be had (in use, a host that is not this machine's) is an
    :class:`~mavhealth.errors.OutputError` naming the address and why, in one line. :meth:`stop` is
    idempotent; the server is also stopped when this object is garbage collected."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = SERVER_NAME):
        if not isinstance(host, str) or type(port) is not int or not 0 <= port <= 65535:
            raise UsageError(f"--foxglove: expected a host name and a port 0..65535, got {host!r}, {port!r}")
        sdk = _sdk()
        self.host = host
        self._sdk = sdk
        self._context = sdk.Context()
        try:
            server = sdk.start_server(name=name, host=host, port=port, context=self._context)
        except RuntimeError as exc:  # the SDK's FoxgloveError
            why = _reason(exc)
            if "in use" in why:
                why = (f"port {port} is already in use (another program listens there); choose another with "
                       "--foxglove HOST:PORT")
            else:
                why = f"the Foxglove server cannot listen there: {why}"
            raise OutputError(f"ws://{self._netloc(host, port)}", why) from None
        self.port = server.port
        self._stop = weakref.finalize(self, server.stop)  # a run that never made its sink still stops it
        self._sink_made = False  # a flag, not the sink: no cycle keeps this object from its finalizer
        log.info("serving Foxglove on %s", self.url)

    @staticmethod
    def _netloc(host: str, port: int) -> str:
        return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"

    @property
    def url(self) -> str:
        return f"ws://{self._netloc(self.host, self.port)}"

    @property
    def running(self) -> bool:
        return self._stop.alive

    def __repr__(self) -> str:
        return f"FoxgloveServer({self.url!r}{'' if self.running else ', stopped'})"

    def sink(self, n_motors: int, limits: McapLimits | None = None) -> FoxgloveLiveSink:
        """The run's sink on this server (one per server: its close stops the server)."""
        if not self.running:
            raise UsageError(f"{self!r}: sink() after stop()")
        if self._sink_made:
            raise UsageError(f"{self!r}: one run's sink per server")
        self._sink_made = True
        return FoxgloveLiveSink(self, n_motors, limits=limits)

    def stop(self) -> None:
        self._stop()

    def _channel(self, topic: str, schema: dict):
        """A channel of ``topic`` with the JSON ``schema`` (as the MCAP has it), advertised to clients."""
        sdk = self._sdk
        return sdk.Channel(topic, message_encoding="json", context=self._context,
                           schema=sdk.Schema(name=schema["title"], encoding="jsonschema",
                                             data=json.dumps(schema).encode()))


class FoxgloveLiveSink(ClosedOnExit):
    """Publishes a run's estimates, alerts and notices on ``server`` (see the module doc), encoded as the
    MCAP sink encodes them. Made by :meth:`FoxgloveServer.sink`.

    An error of the server while publishing is raised as :class:`~mavhealth.errors.OutputError` (the
    session then drops this output and the run goes on). ``close(summary)`` unadvertises the channels
    and stops the server; a second call does nothing; publishing after it raises ``UsageError``."""

    kind = "foxglove"  # the output's name in the summary's output_errors
    wants_messages = False  # the input messages are not served: the session makes none for this sink
    close_failed = "could not stop the Foxglove server"

    def __init__(self, server: FoxgloveServer, n_motors: int, limits: McapLimits | None = None):
        limits = McapLimits() if limits is None else limits
        self.n_motors = n_motors
        self.path = server.url  # the summary's output_errors name it
        self._server = server
        self._counts = Counts()
        self._encoder = EventEncoder(n_motors, limits, self._counts, self)
        self._closed = False
        try:
            self._loe = server._channel(LOE_TOPIC, self._encoder.loe_schema())
            self._state = server._channel(STATE_TOPIC, self._encoder.state_schema())
            self._alert = server._channel(ALERT_TOPIC, FOXGLOVE_LOG_SCHEMA)
        except RuntimeError as exc:
            raise OutputError(self.path, f"cannot advertise the channels: {_reason(exc)}") from None

    def __repr__(self) -> str:
        return f"FoxgloveLiveSink({self.path!r}, n_motors={self.n_motors})"

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def counts(self) -> dict[str, int]:
        """What was dropped or left out so far (the MCAP sink's counts, for these channels)."""
        return dict(self._counts.values)

    def estimate(self, e: Estimate) -> None:
        """One message on /mavhealth/loe and one on /mavhealth/state."""
        if self._closed:
            self._raise_closed("estimate")
        step = self._encoder.estimate(e)
        if step is not None:
            ns, loe, state = step
            self._publish(self._loe, loe, ns)
            self._publish(self._state, state, ns)

    def alert(self, a: Alert) -> None:
        """One foxglove.Log message on /mavhealth/alert."""
        if self._closed:
            self._raise_closed("alert")
        encoded = self._encoder.alert(a)
        if encoded is not None:
            self._publish(self._alert, encoded[1], encoded[0])

    def notice(self, n: Notice) -> None:
        """A state of the link as a foxglove.Log WARNING on /mavhealth/alert (``mavhealth/link``)."""
        if self._closed:
            self._raise_closed("notice")
        encoded = self._encoder.notice(n)
        if encoded is not None:
            self._publish(self._alert, encoded[1], encoded[0])

    def close(self, summary: dict | None = None) -> None:
        """Unadvertises the channels and stops the server (the summary is the MCAP's and the JSON's)."""
        if self._closed:
            return
        self._closed = True
        try:
            for channel in (self._loe, self._state, self._alert):
                channel.close()
        except RuntimeError as exc:
            raise OutputError(self.path, f"cannot close its channels: {_reason(exc)}") from None
        finally:
            self._server.stop()

    def _publish(self, channel, data: bytes, ns: int) -> None:
        try:
            channel.log(data, log_time=ns)
        except RuntimeError as exc:
            raise OutputError(self.path, _reason(exc)) from None

    def _raise_closed(self, what: str) -> None:
        raise UsageError(f"{self!r}: {what}() after close()")
