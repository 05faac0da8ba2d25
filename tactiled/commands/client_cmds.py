"""Clients of the running daemon: status, watch, grasp, release, reset, estop, lift, wait-ready.

Each finds the control socket by ``--socket``, ``$TACTILED_SOCKET``, the config's
``runtime.socket``, then the default path (docs/design.md §7), and exits 69 with a hint on where
it looked when no daemon answers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tactiled.errors import ConfigError, DaemonUnreachable, Exit, TactiledError, Timeout
from tactiled.runtime.client import Client
from tactiled.runtime.paths import client_socket_path


def _add_socket(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--socket",
        metavar="PATH",
        help="control socket (default: $TACTILED_SOCKET, runtime.socket, /run/tactiled/control.sock "
        "as root, else $XDG_RUNTIME_DIR/tactiled/control.sock)",
    )
    p.add_argument("--config", help="config file, for runtime.socket (default: the usual search)")


def _register_status(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="the running daemon's state")
    _add_socket(p)
    p.add_argument("--json", action="store_true", help="print the status object as it is")
    p.set_defaults(func=_status)


def _register_watch(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("watch", help="live view of readings, grasp state and events")
    _add_socket(p)
    p.add_argument("--json", action="store_true", help="print the streamed objects, one per line")
    p.add_argument(
        "--rate", type=float, default=10.0, metavar="HZ", help="updates per second (default 10)"
    )
    p.add_argument(
        "--count", type=int, default=0, metavar="N", help="stop after N state updates (0: never)"
    )
    p.set_defaults(func=_watch)


def _simple_command(name: str, help_: str) -> Callable[[argparse._SubParsersAction], None]:
    def register_one(sub: argparse._SubParsersAction) -> None:
        p = sub.add_parser(name, help=help_)
        _add_socket(p)
        p.add_argument("--json", action="store_true", help="print the reply object")
        p.set_defaults(func=_simple, method=name)

    return register_one


def _register_lift(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("lift", help="move the lift axis by MM millimetres (+ up)")
    _add_socket(p)
    p.add_argument("mm", type=float, help="distance in mm")
    p.add_argument("--speed", type=float, default=None, metavar="MM_S", help="speed in mm/s")
    p.add_argument("--json", action="store_true", help="print the reply object")
    p.set_defaults(func=_lift)


def _register_wait_ready(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("wait-ready", help="wait until the daemon is ready (exit 75 on timeout)")
    _add_socket(p)
    p.add_argument("--timeout", type=float, default=30.0, metavar="S", help="seconds (default 30)")
    p.set_defaults(func=_wait_ready)


COMMANDS = {
    "status": _register_status,
    "watch": _register_watch,
    "grasp": _simple_command(
        "grasp", "enable the drives and grasp (soft touch, classify, re-push)"
    ),
    "release": _simple_command("release", "open the fingers"),
    "reset": _simple_command(
        "reset", "clear a latched fault or emergency stop (drives stay disabled)"
    ),
    "estop": _simple_command("estop", "emergency stop: quick stop every axis, latched until reset"),
    "lift": _register_lift,
    "wait-ready": _register_wait_ready,
}


def register(sub: argparse._SubParsersAction, only: str | None = None) -> None:
    """Every client command, or (``only``) just the one being run: argparse builds a parser
    per command, and all eight cost a client's start 5 ms more than the one it runs."""
    for name, register_one in COMMANDS.items():
        if only is None or name == only:
            register_one(sub)


def socket_path(args: argparse.Namespace) -> tuple[str, str]:
    config_socket = None
    if not args.socket:
        from tactiled.config import load_config  # only when the config names the socket

        try:
            config_socket = load_config(getattr(args, "config", None)).runtime.socket
        except ConfigError as e:
            if getattr(args, "config", None):
                raise
            import logging  # here: a client command imports logging only to log

            logging.getLogger("tactiled.client").debug("config not used for the socket path: %s", e)
    path, origin = client_socket_path(args.socket, config_socket)
    return str(path), origin


def _connect(args: argparse.Namespace, timeout_s: float = 5.0) -> Client:
    path, origin = socket_path(args)
    return Client.connect(path, origin, timeout_s=timeout_s)


def _print_json(obj: object) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


# ---------------------------------------------------------------------------- status
def _num(v: object, fmt: str = "{:.3f}") -> str:
    if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
        return fmt.format(v)
    return "-" if v is None else str(v)


def _fault_text(fault: object) -> str | None:
    if isinstance(fault, dict):
        return str(fault.get("reason"))
    return None if fault is None else str(fault)


def format_status(st: dict[str, object]) -> str:
    """The human view of a ``status`` object (``--json`` prints the object itself)."""
    d = st.get("daemon", {})
    lp = st.get("loop", {})
    lat = lp.get("lateness", {})
    ctl = st.get("controller") or {}
    fault = _fault_text(st.get("fault"))
    lines = [
        f"tactiled {d.get('version', '?')} pid {d.get('pid', '?')}  "
        f"{'ready' if d.get('ready') else 'NOT READY (' + str(d.get('phase')) + ')'}  "
        f"up {_num(d.get('uptime_s'), '{:.1f}')} s"
        + (f"  sim {d['scenario']}" if d.get("scenario") else ""),
        f"state     {st.get('state', '?')}" + (f"   FAULT: {fault}" if fault else ""),
    ]
    latched = ctl.get("latched")
    if latched:
        lines.append(f"latched   {latched.get('kind')}: {latched.get('reason')}")
    lines.append(f"object    {ctl.get('object_class') or '-'}")
    axes = st.get("axes") or {}
    for name, f in (ctl.get("fingers") or {}).items():
        ax = axes.get(name) or {}
        lines.append(
            f"{name:<9} class {f.get('class') or '-':<6} phase {f.get('phase') or '-':<9} "
            f"Fmax {_num(f.get('fmax_n'))} N  dr {_num(f.get('dr_mm'), '{:.4f}')} mm  "
            f"pos {_num(ax.get('position_mm'), '{:.2f}')} mm  {ax.get('state', '-')}"
        )
    lift = axes.get("lift")
    if lift:
        lines.append(
            f"lift      pos {_num(lift.get('position_mm'), '{:.2f}')} mm  {lift.get('state')}"
        )
    lines.append(
        f"loop      {lp.get('cycles', 0)} cycles of {_num(lp.get('cycle_ms'), '{:g}')} ms, "
        f"{lp.get('missed_cycles', 0)} missed; lateness p50 {_num(lat.get('p50_us'), '{:.0f}')} µs "
        f"p99 {_num(lat.get('p99_us'), '{:.0f}')} µs max {_num(lat.get('max_us'), '{:.0f}')} µs"
    )
    frames = lp.get("frames") or {}
    if frames:
        lines.append("frames    " + ", ".join(f"{k} {v}" for k, v in frames.items()))
    rec = d.get("recording")
    if rec:
        lines.append(f"recording {rec.get('path')} ({rec.get('state')})")
    return "\n".join(lines)


def _status(args: argparse.Namespace) -> int:
    with _connect(args) as c:
        st = c.call("status")
    if args.json:
        _print_json(st)
    else:
        print(format_status(st))
    return Exit.FAULT if st.get("fault") else Exit.OK  # 79: latched FAULT (README exit codes)


# ---------------------------------------------------------------------------- watch
_SHADES = " .:-=+*#%@"


def _shade(v: object, full_scale_n: float) -> str:
    x = v if isinstance(v, int | float) and math.isfinite(v) else 0.0
    if x <= 0:
        return "·"
    return _SHADES[max(1, min(len(_SHADES) - 1, round(x / full_scale_n * (len(_SHADES) - 1))))]


def force_map(
    fn_n: list[float], full_scale_n: float, layout: dict[str, list[float]] | None = None
) -> list[str]:
    """A small per-element force map, one character per element (· no force … @ full
    scale), placed at the element's position on the fingertip when the layout is known,
    else in rows of √K elements."""
    k = len(fn_n)
    if k == 0:
        return []
    chars = [_shade(v, full_scale_n) for v in fn_n]
    xs = (layout or {}).get("x_mm") or []
    ys = (layout or {}).get("y_mm") or []
    if len(xs) == k and len(ys) == k and k > 1:
        # Rows half the closest element spacing, columns half a row (a terminal cell is
        # about twice as tall as wide), so every element gets a cell of its own; should
        # two share one, the larger force shows.
        nn = min(
            math.hypot(xs[i] - xs[j], ys[i] - ys[j])
            for i in range(k)
            for j in range(i + 1, k)
            if (xs[i], ys[i]) != (xs[j], ys[j])
        )
        cy = nn / 2
        cols = [round((x - min(xs)) / (cy / 2)) for x in xs]
        rows = [round((max(ys) - y) / cy) for y in ys]  # +y up on the fingertip
        if max(cols) < 80 and max(rows) < 30:
            grid = [[" "] * (max(cols) + 1) for _ in range(max(rows) + 1)]
            best = [[-1.0] * (max(cols) + 1) for _ in range(max(rows) + 1)]
            for ch, v, r, c in zip(chars, fn_n, rows, cols, strict=True):
                x = v if isinstance(v, int | float) and math.isfinite(v) else 0.0
                if x > best[r][c]:
                    best[r][c] = x
                    grid[r][c] = ch
            return ["".join(row).rstrip() for row in grid]
    n = max(1, math.ceil(math.sqrt(k)))
    return [" ".join(chars[r : r + n]) for r in range(0, k, n)]


def format_watch(
    state: dict[str, object],
    readings: dict[str, dict[str, object]],
    events: list[str],
    full_scale_n: float = 1.8,
    layout: dict[str, object] | None = None,
) -> str:
    out = [format_status(state), ""]
    maps = {
        f: force_map(r.get("fn_n") or [], full_scale_n, (layout or {}).get(f))
        for f, r in readings.items()
    }
    names = sorted(maps)
    if names:
        width = max([len(line) for m in maps.values() for line in m] + [24]) + 4
        out.append("".join(f"{n} Fn (@ = {full_scale_n:g} N)".ljust(width) for n in names))
        rows = max(len(m) for m in maps.values())
        for i in range(rows):
            out.append(
                "".join((maps[n][i] if i < len(maps[n]) else "").ljust(width) for n in names)
            )
    if events:
        out.append("")
        out.append("recent events:")
        out.extend(f"  {e}" for e in events[-8:])
    return "\n".join(out)


def _state_line(st: dict[str, object]) -> str:
    ctl = st.get("controller") or {}
    fingers = " ".join(
        f"{n}:{f.get('phase')}/{f.get('class') or '-'}/{_num(f.get('fmax_n'), '{:.2f}')}N"
        for n, f in (ctl.get("fingers") or {}).items()
    )
    fault = _fault_text(st.get("fault"))
    return f"{st.get('t_ns', 0) / 1e9:10.3f} s {st.get('state')} {fingers}" + (
        f" FAULT: {fault}" if fault else ""
    )


def _event_line(ev: dict[str, object]) -> str:
    rest = {k: v for k, v in ev.items() if k not in ("class", "type", "t_ns", "finger")}
    who = f" {ev['finger']}" if ev.get("finger") else ""
    extra = " ".join(f"{k}={v}" for k, v in rest.items())
    return f"{ev.get('t_ns', 0) / 1e9:10.3f} s {ev.get('type')}{who} {extra}".rstrip()


def _watch(args: argparse.Namespace) -> int:
    if not (0 < args.rate <= 100):
        raise TactiledError(f"--rate must be in (0, 100] Hz, got {args.rate:g}", Exit.USAGE)
    tty = sys.stdout.isatty() and not args.json
    readings: dict[str, dict[str, object]] = {}
    events: list[str] = []
    states = 0
    with _connect(args) as c:
        first = c.call("status")
        layout = (first.get("daemon") or {}).get("layout")
        full_scale_n = c.call("config.get", {"key": "control.f2_n"})["control.f2_n"]
        for obj in c.watch(rate_hz=args.rate):
            if args.json:
                _print_json(obj)
            cls = obj.get("class")
            if cls == "reading":
                readings[str(obj.get("finger"))] = obj
            elif cls == "event":
                events.append(_event_line(obj))
                del events[:-50]
                if not args.json and not tty:
                    print(events[-1], flush=True)
            elif cls == "dropped":
                raise TactiledError(
                    f"the daemon dropped this watch: {obj.get('reason')}", Exit.FAILURE
                )
            elif cls == "state":
                states += 1
                if tty:
                    view = format_watch(obj, readings, events, full_scale_n, layout)
                    sys.stdout.write("\x1b[H\x1b[2J" + view + "\n")
                    sys.stdout.flush()
                elif not args.json:
                    print(_state_line(obj), flush=True)
                if args.count and states >= args.count:
                    return Exit.OK
    return Exit.OK


# ---------------------------------------------------------------------------- commands
def _simple(args: argparse.Namespace) -> int:
    with _connect(args) as c:
        result = c.call(args.method)
    return _report(args, args.method, result)


def _report(args: argparse.Namespace, method: str, result: object) -> int:
    """Print the reply; a request the daemon declined (``accepted: false``) exits 1."""
    refused = isinstance(result, dict) and result.get("accepted") is False
    if args.json:
        _print_json(result)
    elif refused:
        print(
            f"tactiled: {method} refused: {result.get('reason') or 'no reason given'}",
            file=sys.stderr,
        )
    else:
        print(f"{method}: {_summary(result)}")
    return Exit.FAILURE if refused else Exit.OK


def _summary(result: object) -> str:
    if isinstance(result, dict):
        return ", ".join(f"{k} {v}" for k, v in result.items()) or "ok"
    return "ok" if result in (None, True) else str(result)


def _lift(args: argparse.Namespace) -> int:
    if not math.isfinite(args.mm):
        raise TactiledError(f"lift: MM must be a finite number, got {args.mm}", Exit.USAGE)
    params: dict[str, object] = {"mm": args.mm}
    if args.speed is not None:
        if not (args.speed > 0 and math.isfinite(args.speed)):
            raise TactiledError(f"lift: --speed must be > 0 mm/s, got {args.speed}", Exit.USAGE)
        params["speed_mm_s"] = args.speed
    with _connect(args) as c:
        result = c.call("lift", params)
    return _report(args, "lift", result)


def _wait_ready(args: argparse.Namespace) -> int:
    if not (args.timeout >= 0 and math.isfinite(args.timeout)):
        raise TactiledError(f"--timeout must be ≥ 0 s, got {args.timeout}", Exit.USAGE)
    deadline = time.monotonic() + args.timeout
    last = "no answer yet"
    delay = 0.05
    while True:
        try:
            with _connect(args, timeout_s=max(0.2, min(2.0, deadline - time.monotonic()))) as c:
                st = c.call("status")
            d = st.get("daemon", {})
            if d.get("ready"):
                print(f"ready: state {st.get('state', '?')}")
                return Exit.OK
            last = "the daemon answers but is not ready (cameras or drives not up yet)"
        except DaemonUnreachable as e:
            last = str(e)
        if time.monotonic() + delay > deadline:
            raise Timeout(f"not ready after {args.timeout:g} s: {last}")
        time.sleep(delay)  # a poll interval for a user-facing wait, not a test synchronisation
        delay = min(0.5, delay * 2)


# ---------------------------------------------------------------------------- record
def record_from_daemon(args: argparse.Namespace) -> int:
    """`tactiled record --from-daemon --out NAME`: the running daemon records both sensors
    into ``recording.directory/NAME`` (its StateDirectory) until --frames / --seconds or
    Ctrl-C; the daemon writes, so the recording holds exactly what its loop processed."""
    name = Path(args.out).name
    if name != args.out:
        raise TactiledError(
            f"--from-daemon: --out is a recording name inside the daemon's recording.directory, "
            f"not a path (got {args.out!r}; use {name!r})",
            Exit.USAGE,
        )
    stop = {"now": False}

    def on_signal(*_: object) -> None:
        stop["now"] = True

    import signal  # here: the other client commands need no signal module (its enums)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with _connect(args) as c:
            params: dict[str, object] = {"name": name}
            if getattr(args, "format", None) == "mcap" or name.endswith(".mcap"):
                params = {"name": name.removesuffix(".mcap"), "format": "mcap"}
            started = c.call("record.start", params)
            print(f"recording in the daemon to {started['path']}", file=sys.stderr)
            t_end = time.monotonic() + args.seconds if args.seconds else None
            while not stop["now"]:
                if t_end is not None and time.monotonic() >= t_end:
                    break
                if args.frames:
                    rec = (c.call("status").get("daemon") or {}).get("recording") or {}
                    if min((rec.get("frames") or {"-": 0}).values()) >= args.frames:
                        break
                time.sleep(0.1)  # polling the daemon's progress, at human pace
            result = c.call("record.stop")
            # The daemon's writers finish what is queued in the background: wait for them.
            final = None
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline:
                final = (c.call("status").get("daemon") or {}).get("recording")
                if not final or final.get("path") != result.get("path"):
                    break
                if final.get("state") == "complete":
                    break
                time.sleep(0.1)  # polling the daemon's progress, at human pace
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if final and final.get("path") == result.get("path") and final.get("state") == "complete":
        frames, dropped, errors = final["frames"], final["dropped"], final.get("errors", {})
    else:
        sensors = result.get("sensors") or {}
        frames = {f: r.get("frames") for f, r in sensors.items()}
        dropped = {f: r.get("dropped") for f, r in sensors.items()}
        errors = {f: r.get("error") for f, r in sensors.items() if r.get("error")}
    for finger in frames:
        extra = f", {dropped[finger]} dropped" if dropped.get(finger) else ""
        err = f", error: {errors[finger]}" if errors.get(finger) else ""
        print(f"{finger}: {frames[finger]} frames{extra}{err}")
    print(result.get("path"))
    return Exit.FAILURE if errors else Exit.OK
