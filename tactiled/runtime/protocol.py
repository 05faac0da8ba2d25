"""The control-socket protocol (docs/design.md §7): newline-delimited JSON on a Unix socket.

On connect the daemon sends one ``{"class": "VERSION", ...}`` object. A request is one line
``{"id": <str|int>, "method": <str>, "params": {...}}`` (``params`` optional); the reply is
``{"id", "result"}`` or ``{"id", "error": {"code", "message"}}``. Objects streamed by
``watch`` carry a ``"class"`` (``reading``, ``state``, ``event``, ``dropped``) and no ``id``.

Everything here is pure: parsing and validation never touch the loop, so a malformed request
costs the socket thread only.
"""

from __future__ import annotations

import json
import math

import tactiled

# No `typing` here: every client command imports this module, and typing is ~5 ms of a
# client's start (`python -X importtime`).

PROTOCOL_VERSION = 1
MAX_LINE_BYTES = 64 * 1024  # a longer request line is refused (and skipped to its newline)
MAX_ITEMS = 256  # separators (',' ':') a request may hold: bounds the parse time
MAX_DEPTH = 16  # '{' and '[' a request may open: requests are flat objects
MAX_INT_DIGITS = 19  # integers beyond int64 are refused (Python's int() refuses > 4300 digits)

# Error codes (strings, stable; clients map some to exit codes).
PARSE_ERROR = "parse_error"  # not JSON / not UTF-8
INVALID_REQUEST = "invalid_request"  # JSON but not a request object
TOO_LARGE = "too_large"  # line over MAX_LINE_BYTES
UNKNOWN_METHOD = "unknown_method"
INVALID_PARAMS = "invalid_params"
PERMISSION_DENIED = "permission_denied"  # SO_PEERCRED: not root, not the daemon's user/group
BUSY = "busy"  # request queue full: retry later
REFUSED = "refused"  # the daemon understood and declined (e.g. grasp while faulted)
INTERNAL = "internal"  # a bug; logged with a traceback by the daemon
SHUTTING_DOWN = "shutting_down"


class ProtocolError(Exception):
    def __init__(self, code: str, message: str, req_id: object = None):
        super().__init__(message)
        self.code = code
        self.message = message
        self.req_id = req_id


# Plain slotted classes, not dataclasses or NamedTuples: every client command imports this
# module; dataclasses (with inspect and ast) is a tenth of a bare client's start-up, and
# each NamedTuple compiles generated source when it is defined.
class Param:
    __slots__ = ("kind", "required", "gt", "le")

    def __init__(
        self, kind: str, required: bool = False, gt: float | None = None, le: float | None = None
    ):
        self.kind = kind  # "number" | "int" | "str" | "bool"
        self.required = required
        self.gt = gt
        self.le = le


class Method:
    __slots__ = ("name", "changes_state", "params", "doc", "debug")

    def __init__(
        self,
        name: str,
        changes_state: bool,
        params: dict[str, Param] | None = None,
        doc: str = "",
        debug: bool = False,
    ):
        self.name = name
        self.changes_state = changes_state  # needs a privileged peer (root, daemon user/group)
        self.params = params or {}
        self.doc = doc
        self.debug = debug  # exists only when the daemon runs with --debug-methods


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("status", False, doc="daemon, loop, grasp and drive state"),
        Method(
            "watch",
            False,
            {"rate_hz": Param("number", gt=0, le=100)},
            doc="stream readings and state at rate_hz (default 10) and every event",
        ),
        Method("config.get", False, {"key": Param("str")}, doc="effective config (or one key)"),
        Method("grasp", True, doc="enable the drives and start the grasp (S3)"),
        Method("release", True, doc="open the fingers"),
        Method("reset", True, doc="clear a latched fault or emergency stop"),
        Method("estop", True, doc="emergency stop: quick stop every axis, latched until reset"),
        Method(
            "lift",
            True,
            {"mm": Param("number", required=True), "speed_mm_s": Param("number", gt=0)},
            doc="move the lift axis by mm",
        ),
        Method(
            "record.start",
            True,
            {"name": Param("str"), "frames": Param("bool"), "format": Param("str")},
            doc="start a recording in recording.directory (format dir or mcap)",
        ),
        Method("record.stop", True, doc="finish the recording in progress"),
        Method(
            "debug.stall",
            True,
            {"ms": Param("number", required=True, gt=0, le=10_000)},
            doc="block the loop thread for ms (tests of the watchdog)",
            debug=True,
        ),
    )
}


class Request:
    __slots__ = ("id", "method", "params")

    def __init__(self, id: object, method: str, params: dict[str, object]):
        self.id = id
        self.method = method
        self.params = params

    def __repr__(self) -> str:
        return f"Request(id={self.id!r}, method={self.method!r}, params={self.params!r})"


def version_object(pid: int, debug_methods: bool = False) -> dict[str, object]:
    return {
        "class": "VERSION",
        "name": "tactiled",
        "version": tactiled.__version__,
        "protocol": PROTOCOL_VERSION,
        "pid": pid,
        "methods": sorted(n for n, m in METHODS.items() if debug_methods or not m.debug),
        "max_line_bytes": MAX_LINE_BYTES,
    }


def _check_param(method: str, name: str, spec: Param, value: object, req_id: object) -> object:
    where = f"{method}: params.{name}"
    if spec.kind in ("number", "int"):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ProtocolError(
                INVALID_PARAMS, f"{where}: expected a number, got {value!r}", req_id
            )
        if spec.kind == "int" and not isinstance(value, int):
            raise ProtocolError(
                INVALID_PARAMS, f"{where}: expected an integer, got {value!r}", req_id
            )
        if not math.isfinite(value):
            raise ProtocolError(INVALID_PARAMS, f"{where}: must be finite", req_id)
        if spec.gt is not None and not value > spec.gt:
            raise ProtocolError(
                INVALID_PARAMS, f"{where}: must be > {spec.gt:g}, got {value}", req_id
            )
        if spec.le is not None and not value <= spec.le:
            raise ProtocolError(
                INVALID_PARAMS, f"{where}: must be ≤ {spec.le:g}, got {value}", req_id
            )
        return value
    if spec.kind == "str":
        if not isinstance(value, str) or len(value) > 256:
            raise ProtocolError(INVALID_PARAMS, f"{where}: expected a short string", req_id)
        return value
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise ProtocolError(INVALID_PARAMS, f"{where}: expected true or false", req_id)
        return value
    raise AssertionError(spec.kind)


def parse_request(line: bytes, debug_methods: bool = False) -> Request:
    """One request line (without the newline) → Request, or ProtocolError naming the problem."""
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError(TOO_LARGE, f"request line of {len(line)} bytes > {MAX_LINE_BYTES}")
    # json.loads holds the GIL for the whole parse: ~1 ms for 64 KiB of small items, time the
    # real-time loop would wait. Requests are small objects; refuse many-item ones unparsed.
    items = line.count(b",") + line.count(b":")
    if items > MAX_ITEMS:
        raise ProtocolError(
            TOO_LARGE, f"request has {items} items (',' and ':'), more than {MAX_ITEMS}"
        )
    opens = line.count(b"{") + line.count(b"[")
    if opens > MAX_DEPTH:
        raise ProtocolError(
            TOO_LARGE, f"request opens {opens} objects/arrays, more than {MAX_DEPTH}"
        )
    try:
        obj = json.loads(
            line.decode("utf-8"), parse_int=_parse_int, object_pairs_hook=_no_duplicate_keys
        )
    except UnicodeDecodeError as e:
        raise ProtocolError(PARSE_ERROR, f"request is not UTF-8: {e.reason}") from None
    except ProtocolError:
        raise
    except (ValueError, RecursionError) as e:  # JSONDecodeError is a ValueError
        msg = e.msg if isinstance(e, json.JSONDecodeError) else f"{type(e).__name__}: {e}"
        raise ProtocolError(PARSE_ERROR, f"request is not valid JSON: {msg[:120]}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(INVALID_REQUEST, "a request is a JSON object {id, method, params}")
    req_id = obj.get("id")
    if not (req_id is None or isinstance(req_id, str | int)) or isinstance(req_id, bool):
        raise ProtocolError(INVALID_REQUEST, "id must be a string or an integer")
    if isinstance(req_id, str) and len(req_id) > 128:
        raise ProtocolError(INVALID_REQUEST, "id longer than 128 characters")
    extra = set(obj) - {"id", "method", "params"}
    if extra:
        raise ProtocolError(
            INVALID_REQUEST,
            f"unknown request field(s): {', '.join(sorted(map(str, extra)))}",
            req_id,
        )
    method = obj.get("method")
    if not isinstance(method, str):
        raise ProtocolError(INVALID_REQUEST, "method must be a string", req_id)
    spec = METHODS.get(method)
    if spec is None or (spec.debug and not debug_methods):
        known = ", ".join(sorted(n for n, m in METHODS.items() if debug_methods or not m.debug))
        raise ProtocolError(UNKNOWN_METHOD, f"unknown method {method[:64]!r}; have {known}", req_id)
    params = obj.get("params", {})
    if params is None:
        params = {}
    if not isinstance(params, dict):
        raise ProtocolError(INVALID_PARAMS, f"{method}: params must be an object", req_id)
    spec_params = spec.params
    unknown = set(params) - set(spec_params)
    if unknown:
        names = ", ".join(sorted(str(u)[:32] for u in unknown))
        allowed = ", ".join(spec_params) or "none"
        raise ProtocolError(
            INVALID_PARAMS, f"{method}: unknown params {names} (allowed: {allowed})", req_id
        )
    clean: dict[str, object] = {}
    for name, p in spec_params.items():
        if name in params:
            clean[name] = _check_param(method, name, p, params[name], req_id)
        elif p.required:
            raise ProtocolError(INVALID_PARAMS, f"{method}: params.{name} is required", req_id)
    return Request(req_id, method, clean)


def _parse_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise ProtocolError(
            INVALID_REQUEST, f"integer of {digits} digits (at most {MAX_INT_DIGITS})"
        )
    return int(text)


def _no_duplicate_keys(pairs: list[tuple[str, object]]) -> dict[str, object]:
    out: dict[str, object] = {}
    for key, value in pairs:
        if key in out:
            raise ProtocolError(INVALID_REQUEST, f"duplicate key {key[:32]!r}")
        out[key] = value
    return out


def _default(o: object) -> object:
    # numpy arrays and scalars, by duck type: clients must not import numpy (start-up time)
    if hasattr(o, "tolist"):
        return o.tolist()
    if hasattr(o, "value") and hasattr(o, "name"):  # enums
        return o.value
    if isinstance(o, set | tuple | frozenset):
        return list(o)
    return str(o)


def encode(obj: dict[str, object]) -> bytes:
    """One protocol object → one line. NaN/inf become null (JSON has neither)."""
    text = json.dumps(obj, default=_default, separators=(",", ":"), allow_nan=True)
    if "NaN" in text or "Infinity" in text:
        text = json.dumps(_finite(obj), default=_default, separators=(",", ":"))
    return text.encode() + b"\n"


def _finite(o: object) -> object:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    if hasattr(o, "tolist"):
        return _finite(o.tolist())
    return o


def reply(req_id: object, result: object) -> dict[str, object]:
    return {"id": req_id, "result": result}


def error(req_id: object, code: str, message: str) -> dict[str, object]:
    return {"id": req_id, "error": {"code": code, "message": message}}
