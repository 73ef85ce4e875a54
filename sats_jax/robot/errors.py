"""Typed errors of the crane link: one class per way the controller or the link can fail.

Two families under ``CraneError`` (itself a ``RobotError`` of the interface):

* link errors, raised by the client itself: ``CraneConnectError`` (cannot
  connect), ``CraneDisconnected`` (the connection dropped mid-request),
  ``CraneTimeout`` (no reply in time), ``CraneProtocolError`` (a reply that
  makes no sense), ``HandshakeError``;
* controller errors, one class per ``ERR`` reason code of the protocol
  (``ERROR_CLASSES``), all ``ControllerError`` with ``code``, ``seq`` and the
  reply's fields.

Every error carries the request's ``seq`` (None if none was sent), so a
caller can retry the very request; the controller answers a repeated
sequence number without moving twice.
"""

from __future__ import annotations

from sats_jax.robot import interface
from sats_jax.robot import protocol as P


class CraneError(interface.RobotError):
  """Base of the crane link's errors.

  Attributes:
    seq: sequence number of the failed request, or None.
    request: the request line, or None.
  """

  def __init__(self, message: str, seq: int | None = None, request: str | None = None):
    super().__init__(message)
    self.seq = seq
    self.request = request


class CraneConnectError(CraneError):
  """The controller cannot be reached (refused, unreachable, timed out)."""


class CraneDisconnected(CraneError):
  """The connection dropped before the final reply came."""


class CraneTimeout(CraneError):
  """No final reply within the timeout (the request may or may not have run)."""


class CraneProtocolError(CraneError):
  """A reply that does not fit the protocol (or a reply line far too long)."""


class HandshakeError(CraneError):
  """HELLO failed for a reason other than version or token."""


class ControllerError(CraneError):
  """The controller answered ``ERR``.

  Attributes:
    code: the reason code (a key of ``protocol.ERROR_CODES``).
    fields: the reply's ``key=value`` fields (positions after a motion error).
  """
  code = ""

  def __init__(self, message: str, seq: int | None = None, request: str | None = None,
               fields: dict[str, str] | None = None):
    super().__init__(message, seq, request)
    self.fields = dict(fields or {})


class RequestSyntaxError(ControllerError):
  """ERR SYNTAX: no valid sequence number or no command."""
  code = "SYNTAX"


class LineTooLongError(ControllerError):
  """ERR TOOLONG: request line longer than 128 bytes."""
  code = "TOOLONG"


class BadCharError(ControllerError):
  """ERR BADCHAR: a byte outside printable ASCII (0x20-0x7e) in the line."""
  code = "BADCHAR"


class UnknownCommandError(ControllerError):
  """ERR UNKNOWN: unknown command."""
  code = "UNKNOWN"


class AuthError(ControllerError, HandshakeError):
  """ERR AUTH: HELLO with the shared token required first, or wrong token."""
  code = "AUTH"


class BadArgumentsError(ControllerError):
  """ERR ARGS: wrong number of arguments or a malformed argument."""
  code = "ARGS"


class OutOfRangeError(ControllerError):
  """ERR RANGE: an argument outside its range."""
  code = "RANGE"


class VersionError(ControllerError, HandshakeError):
  """ERR VERSION: unsupported protocol version."""
  code = "VERSION"


class UnsupportedError(ControllerError, interface.UnsupportedActionError):
  """ERR UNSUPPORTED: not available on this controller (DoF, world-backed)."""
  code = "UNSUPPORTED"


class SeqReusedError(ControllerError):
  """ERR SEQ: sequence number reused with a different request."""
  code = "SEQ"


class BusyError(ControllerError):
  """ERR BUSY: a motion is in progress."""
  code = "BUSY"


class StuckServoError(ControllerError):
  """ERR STUCK: a servo did not reach its target."""
  code = "STUCK"


class StoppedError(ControllerError):
  """ERR STOPPED: the motion was stopped by STOP."""
  code = "STOPPED"


class WatchdogError(ControllerError):
  """ERR WATCHDOG: no request within the watchdog period during a motion."""
  code = "WATCHDOG"


class NoFrameError(ControllerError):
  """ERR NOFRAME: this controller has no camera."""
  code = "NOFRAME"


class BackendError(ControllerError):
  """ERR BACKEND: the simulated world behind the emulator failed."""
  code = "BACKEND"


ERROR_CLASSES: dict[str, type[ControllerError]] = {
    cls.code: cls for cls in (
        RequestSyntaxError, LineTooLongError, BadCharError, UnknownCommandError, AuthError,
        BadArgumentsError, OutOfRangeError, VersionError, UnsupportedError, SeqReusedError, BusyError,
        StuckServoError, StoppedError, WatchdogError, NoFrameError, BackendError,
    )
}


def from_reply(reply: P.Reply, request: str | None = None) -> ControllerError:
  """The typed error for an ``ERR`` reply."""
  cls = ERROR_CLASSES.get(reply.code, ControllerError)
  where = f" (request {request!r})" if request else ""
  meaning = P.ERROR_CODES.get(reply.code, "an error code this client does not know")
  error = cls(f"controller error {reply.code}: {meaning}{where}", reply.seq, request, reply.fields)
  error.code = reply.code
  return error
