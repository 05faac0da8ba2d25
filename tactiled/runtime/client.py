"""A blocking client of the control socket, for the CLI and for scripts.

    with Client.connect("/run/tactiled/control.sock") as c:
        print(c.call("status"))
        for obj in c.watch(rate_hz=5):
            ...

Connection problems become DaemonUnreachable (exit 69) with a hint that names the path and
where the path came from; error replies become ClientError with the daemon's code.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

from tactiled.errors import DaemonUnreachable, Exit, TactiledError
from tactiled.runtime import protocol as P

# daemon error code -> CLI exit code
_EXIT_FOR_CODE = {
    P.PERMISSION_DENIED: Exit.PERMISSION,
    P.REFUSED: Exit.FAILURE,
    P.INVALID_PARAMS: Exit.USAGE,
    P.UNKNOWN_METHOD: Exit.USAGE,
    P.BUSY: Exit.UNAVAILABLE,  # a full client table or queue: the daemon cannot take us now
    P.SHUTTING_DOWN: Exit.UNAVAILABLE,
}


class ClientError(TactiledError):
    """The daemon answered with an error."""

    def __init__(self, method: str, code: str, message: str):
        super().__init__(f"{method}: {message} ({code})", _EXIT_FOR_CODE.get(code, Exit.SOFTWARE))
        self.code = code


def _hint(path: Path, origin: str) -> str:
    return (
        f"looked at {path} ({origin}); is the daemon running (`systemctl status tactiled`, or "
        "`tactiled run`)? Use --socket PATH or $TACTILED_SOCKET for another daemon"
    )


class Client:
    def __init__(self, sock: socket.socket, path: Path, origin: str):
        self.sock = sock
        self.path = path
        self.origin = origin
        self._buf = bytearray()
        self._next_id = 1
        self.version: dict[str, object] = self._read_object()
        if "error" in self.version:  # refused at the door, e.g. too many clients
            e = self.version["error"]
            raise ClientError("connect", str(e.get("code")), str(e.get("message")))
        if self.version.get("class") != "VERSION":
            raise TactiledError(f"{path}: not a tactiled control socket (no VERSION greeting)")

    @classmethod
    def connect(
        cls, path: str | os.PathLike, origin: str = "--socket", timeout_s: float = 5.0
    ) -> Client:
        path = Path(path)
        deadline = time.monotonic() + timeout_s
        delay_s = 0.002
        while True:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
            s.settimeout(timeout_s)
            try:
                s.connect(str(path))
                break
            except BlockingIOError:
                # EAGAIN: the listen backlog is full (a burst of clients). It drains as the
                # daemon accepts: retry within the timeout instead of calling it unreachable.
                s.close()
                if time.monotonic() + delay_s > deadline:
                    raise DaemonUnreachable(
                        f"cannot connect to {path}: the daemon's listen backlog stayed full "
                        f"for {timeout_s:g} s: {_hint(path, origin)}"
                    ) from None
                time.sleep(delay_s)
                delay_s = min(delay_s * 2, 0.05)
            except FileNotFoundError:
                s.close()
                raise DaemonUnreachable(
                    f"no control socket at {path}: {_hint(path, origin)}"
                ) from None
            except PermissionError:
                s.close()
                raise TactiledError(
                    f"not permitted to connect to {path}: join the socket's group "
                    f"(`ls -l {path}`) or run as root",
                    Exit.PERMISSION,
                ) from None
            except (ConnectionRefusedError, TimeoutError, OSError) as e:
                s.close()
                raise DaemonUnreachable(
                    f"cannot connect to {path}: {getattr(e, 'strerror', None) or e}: "
                    f"{_hint(path, origin)}"
                ) from None
        try:
            return cls(s, path, origin)
        except TactiledError:
            s.close()
            raise
        except (TimeoutError, ConnectionError, OSError) as e:
            s.close()
            raise DaemonUnreachable(f"{path}: no greeting from the daemon: {e}") from None

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.sock.close()

    def _read_object(self) -> dict[str, object]:
        while True:
            nl = self._buf.find(b"\n")
            if nl >= 0:
                line = bytes(self._buf[:nl])
                del self._buf[: nl + 1]
                try:
                    obj = json.loads(line)
                except json.JSONDecodeError as e:
                    raise TactiledError(f"{self.path}: daemon sent invalid JSON: {e.msg}") from None
                if not isinstance(obj, dict):
                    raise TactiledError(f"{self.path}: daemon sent a non-object: {line[:80]!r}")
                return obj
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                raise TactiledError(
                    f"{self.path}: the daemon did not answer in time", Exit.TIMEOUT
                ) from None
            except OSError as e:
                raise DaemonUnreachable(
                    f"{self.path}: connection lost: {e.strerror or e}"
                ) from None
            if not data:
                raise DaemonUnreachable(f"{self.path}: the daemon closed the connection")
            self._buf += data

    def send(self, method: str, params: dict[str, object] | None = None) -> int:
        req_id = self._next_id
        self._next_id += 1
        msg = {"id": req_id, "method": method, "params": params or {}}
        try:
            self.sock.sendall(json.dumps(msg).encode() + b"\n")
        except OSError as e:
            raise DaemonUnreachable(f"{self.path}: connection lost: {e.strerror or e}") from None
        return req_id

    def call(self, method: str, params: dict[str, object] | None = None) -> object:
        """Send one request and return its result; stream objects in between are skipped."""
        req_id = self.send(method, params)
        while True:
            obj = self._read_object()
            if obj.get("id") != req_id or "class" in obj:
                if obj.get("id") is None and "error" in obj:  # e.g. too many clients
                    e = obj["error"]
                    raise ClientError(method, str(e.get("code")), str(e.get("message")))
                continue
            if "error" in obj:
                e = obj["error"]
                raise ClientError(method, str(e.get("code")), str(e.get("message")))
            return obj.get("result")

    def watch(self, rate_hz: float = 10.0) -> Iterator[dict[str, object]]:
        """Subscribe and yield stream objects (``reading``, ``state``, ``event``, ...)."""
        self.call("watch", {"rate_hz": rate_hz})
        self.sock.settimeout(None)
        while True:
            obj = self._read_object()
            if "class" in obj:
                yield obj
                if obj["class"] == "dropped":
                    return
