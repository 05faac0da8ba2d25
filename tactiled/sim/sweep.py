"""A randomized sweep of objects through the whole twin (``tests/test_sim_sweep.py``).

Each object — shape, width, stiffness 0.02–10⁴ N/mm (log-uniform), mass 2–150 g,
μ_s 0.3–1.5 (μ_k = 0.8 μ_s), seed — is grasped and lifted by the real imaging, control
and CAN code on the twin. To keep 200 runs affordable the sensors are rendered at
320×240 and 30 fps (the same renderer, extractor and force model, at a quarter of the
pixels); physics, control timing and CAN are unchanged.

Per object it records the physics' own ΔF (``probe_delta_f``: the true Fmax rise over
the progress time after contact at the approach velocity) — the reference class by R4 —
the class the controller decided, the largest true element force, and the outcome
(lifted, dropped, not lifted). ``python -m tactiled.sim.sweep --n 200 --out FILE.md``
writes the results table (docs/sweep-results.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import sys
from pathlib import Path
from typing import Any

import numpy as np

from tactiled.config import Config
from tactiled.imaging.layout import SensorMap
from tactiled.sim.physics import SHAPES, ObjectSpec, probe_delta_f
from tactiled.sim.scenario import Scenario, Step

LIFT_AT_S = 7.0
DURATION_S = 13.0  # the lift gets 6 s: a heavy soft object takes three raises and a probe
MASS_BINS_G = (2, 10, 30, 60, 100, 150)
THIN_WALL_BELOW_N_MM = 1.0  # walls softer than this are thin walls that can be crushed
VERY_SOFT_BELOW_N_MM = 0.1
CRUSH_RANGE_N = (1.5, 8.0)  # side force that buckles a thin wall (a paper cup: 2 N)
MU_BINS = (0.3, 0.6, 0.9, 1.2, 1.5)
HOLD_REASONS = ("F1", "F2", "coupled", "grip", "ceiling", "squeeze", "wall_travel")
"""`repush_stop` reasons of a finger holding at its stop force (docs/state-machine.md)."""


def sweep_config(distinguish_at_stop: bool = True, grip_adaptation: bool = True) -> Config:
    cfg = Config()
    cfg.control.grip_adaptation = grip_adaptation
    for cam in (cfg.camera.left, cfg.camera.right):
        cam.width_px, cam.height_px, cam.fps = 320, 240, 30.0
    cfg.control.distinguish_at_stop = distinguish_at_stop
    return cfg


def crush_force_n(stiffness_n_mm: float, width_mm: float, u: float) -> float | None:
    """A thin wall's crush force (side force on one fingertip), from a uniform draw `u`:
    log-uniform over CRUSH_RANGE_N, and never more than the force that pushes the wall in
    by a quarter of the object's width (a wall that folds that far is crushed). Stiffer
    walls (≥ THIN_WALL_BELOW_N_MM) are not crushed by a fingertip: None (nor, in `run_one`,
    walls whose reference ΔF reads hard)."""
    if stiffness_n_mm >= THIN_WALL_BELOW_N_MM:
        return None
    lo, hi = CRUSH_RANGE_N
    drawn = lo * (hi / lo) ** u
    return float(min(drawn, stiffness_n_mm * width_mm / 4.0))


def needed_grip_n(obj: ObjectSpec) -> float:
    """Side force per fingertip that carries the weight by static friction on two
    fingertips: m·g / (2 μ_s) (the taper's wedge ignored: a lower bound is not claimed)."""
    return obj.mass_g / 1000.0 * 9.81 / (2.0 * obj.friction_static)


def holdable(obj: ObjectSpec) -> bool:
    """The twin's verdict: a grip that carries the weight lies below the crush force."""
    return bool(obj.crush_force_n is None or needed_grip_n(obj) < obj.crush_force_n)


def random_objects(n: int, seed: int) -> list[tuple[ObjectSpec, int]]:
    rng = np.random.default_rng(seed)
    # crush forces from their own stream: the objects' other draws stay as they were
    crush_u = np.random.default_rng([seed, 1]).uniform(0.0, 1.0, n)
    out = []
    for i in range(n):
        mu_s = float(rng.uniform(0.3, 1.5))
        obj = ObjectSpec(
            shape=str(SHAPES[int(rng.integers(len(SHAPES)))]),
            width_mm=float(rng.uniform(30.0, 80.0)),
            stiffness_n_mm=float(10 ** rng.uniform(math.log10(0.02), 4.0)),
            friction_static=mu_s,
            friction_kinetic=0.8 * mu_s,
            mass_g=float(rng.uniform(2.0, 150.0)),
            crush_force_n=None,
        )
        obj = dataclasses.replace(
            obj,
            crush_force_n=crush_force_n(obj.stiffness_n_mm, obj.width_mm, float(crush_u[i])),
        )
        out.append((obj, seed * 10_000 + i))
    return out


def run_one(args: tuple[ObjectSpec, int, bool, bool]) -> dict[str, Any]:
    from tactiled.sim.run import run_scenario

    obj, seed, ext, grip = args
    cfg = sweep_config(ext, grip)
    m = SensorMap.default(320, 240)
    pos = np.stack([m.x_mm, m.y_mm], 1)
    dF = probe_delta_f(
        obj,
        pos,
        v_mm_s=cfg.control.vp_mm_s * cfg.control.approach_ratio,
        contact_n=cfg.control.contact_n,
        progress_s=cfg.control.progress_time_s,
        seed=seed,
    )
    if dF >= cfg.control.hard_above_n:
        # a wall that reads hard (R4) is not one a fingertip crushes: the controller may
        # squeeze it to F2, and its crush force is taken to lie beyond that
        obj = dataclasses.replace(obj, crush_force_n=None)
    scen = Scenario(
        name=f"sweep-{seed}",
        seed=seed,
        duration_s=DURATION_S,
        object=obj,
        script=(Step(0.2, "grasp", {}), Step(LIFT_AT_S, "lift", {"mm": 8.0, "speed_mm_s": 4.0})),
    )
    out = run_scenario(scen, cfg)
    r = out.result
    lifted = r["object_lifted_mm"] > 4.0 and not r["dropped"]
    if r["crushed"]:
        outcome = "crushed"
    elif r["dropped"]:
        outcome = "dropped"
    elif lifted:
        outcome = "lifted"
    else:
        outcome = "not lifted"
    return {
        "seed": seed,
        "object": dataclasses.asdict(obj),
        "delta_f_ref_n": dF,
        "object_class": r["object_class"],
        "finger_classes": r["finger_classes"],
        "max_element_true_n": r["max_element_true_n"],
        "max_fmax_n": r["max_fmax_n"],
        "estop": r["estop"],
        "estop_reason": r["estop_reason"],
        "outcome": outcome,
        "refused": [x.get("reason") for x in r["refused"]],
        "wall_s": r["wall_s"],
        "grip_adaptation": grip,
        "holdable": holdable(obj),
        "needed_grip_n": needed_grip_n(obj),
        "max_grip_n": r["max_grip_n"],
        "time_to_hold_s": _time_to_hold_s(out.events),
        "grip_ceiling": any(e.type == "grip_ceiling" for e in out.events),
        "grip_limit": _abandoned_for(out.events),
        "grip_probe": [
            f"{e.values['stage']}:{e.values['limit']}"
            for e in out.events
            if e.type == "grip_probe" and e.values.get("stage") != "lower"
        ],
    }


def _abandoned_for(events: list) -> str | None:
    """The limit for which a lift was abandoned (`lift_done` reason `grip_limit: <limit>`),
    or None. A `grip_limit` reported once the lift is done (a slip of a held-up object at a
    limit) abandons nothing: the object stays up."""
    for e in events:
        reason = (e.values.get("reason") or "") if e.type == "lift_done" else ""
        if reason.startswith("grip_limit: "):
            return reason.removeprefix("grip_limit: ")
    return None


def _time_to_hold_s(events: list) -> float | None:
    """From the first contact to the first instant every finger held at its stop force
    (the lift may start), from the events; None when that never happened."""
    t0 = next((e.t_ns for e in events if e.type == "contact"), None)
    done = next((e.t_ns for e in events if e.type == "lift_start"), None)
    stops: dict[str, int] = {}
    for e in events:
        if e.type == "repush_stop" and e.values.get("reason") in HOLD_REASONS:
            stops.setdefault(e.finger, e.t_ns)
        if len(stops) == 2:
            done = min(done, max(stops.values())) if done is not None else max(stops.values())
            break
    if t0 is None or done is None:
        return None
    return (done - t0) / 1e9


def run_sweep(
    n: int,
    seed: int = 7,
    processes: int = 2,
    distinguish_at_stop: bool = True,
    grip_adaptation: bool = True,
) -> list[dict]:
    jobs = [(o, s, distinguish_at_stop, grip_adaptation) for o, s in random_objects(n, seed)]
    if processes <= 1:
        return [run_one(j) for j in jobs]
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(processes) as pool:
        return pool.map(run_one, jobs, chunksize=1)


def expected_class(delta_f_n: float, threshold_n: float = 0.08, margin: float = 0.25) -> str | None:
    """R4 on the reference ΔF, or None when it lies within ±margin of the threshold."""
    if delta_f_n >= threshold_n * (1 + margin):
        return "hard"
    if delta_f_n < threshold_n * (1 - margin):
        return "soft"
    return None


def _bin(v: float, edges: tuple) -> str:
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        if v < hi or hi == edges[-1]:
            return f"{lo:g}–{hi:g}"
    return f"≥{edges[-1]:g}"


def markdown(rows: list[dict], f2_n: float = 1.8) -> str:
    n = len(rows)
    judged = [r for r in rows if expected_class(r["delta_f_ref_n"]) is not None]
    right = [r for r in judged if r["object_class"] == expected_class(r["delta_f_ref_n"])]
    soft_ref = [r for r in rows if r["delta_f_ref_n"] < 0.08 or r["object_class"] == "soft"]
    over = [r for r in soft_ref if r["max_element_true_n"] >= f2_n]
    out = [
        "# Twin sweep: random objects through the whole stack",
        "",
        "Generated by `python -m tactiled.sim.sweep` (tactiled/sim/sweep.py; the same runs as "
        "`pytest -m sweep tests/test_sim_sweep.py`). Sensors rendered at 320×240, 30 fps; "
        "`control.distinguish_at_stop: true` (docs/twin.md); the figures above the side-by-side "
        "table are with `control.grip_adaptation` on (the default). Outcome after a grasp at 0.2 s and "
        f"an 8 mm lift requested at {LIFT_AT_S:g} s: *lifted* (object rose with the fingers), "
        "*dropped* (physics: slid > 5 mm or fell), *crushed* (a fingertip's side force passed "
        "the object's crush force at any time), *not lifted* (lift refused, or deferred until "
        "every finger holds at its stop force and not started within the run, or emergency "
        "stop; docs/state-machine.md).",
        "",
        f"- objects: {n}; with the reference ΔF clearly away (±25 %) from 0.08 N: {len(judged)}, "
        f"classified right: {len(right)}",
        f"- soft objects (reference ΔF < 0.08 N or classified soft): {len(soft_ref)}; "
        f"largest true element force among them: "
        f"{max((r['max_element_true_n'] for r in soft_ref), default=0):.3f} N (F2 = {f2_n} N); "
        f"above F2: {len(over)}",
        f"- emergency stops: {sum(r['estop'] for r in rows)}; outcomes: "
        + ", ".join(
            f"{k} {sum(r['outcome'] == k for r in rows)}"
            for k in ("lifted", "dropped", "crushed", "not lifted")
        ),
        "- drops by class (dropped / lifted+dropped): "
        + ", ".join(
            f"{c} {sum(r['outcome'] == 'dropped' for r in rows if r['object_class'] == c)}/"
            f"{sum(r['outcome'] in ('lifted', 'dropped') for r in rows if r['object_class'] == c)}"
            for c in ("soft", "hard")
        )
        + " — the paper's rules hold a soft object at F1 (Fmax 0.5 N); grip adaptation holds it"
        " at the total force its weight needs, within the squeeze limits (`control.grip_*`)",
        "- soft objects with max Fmax < 0.45 N (very soft walls: below the paper's F1; with "
        "grip adaptation that is where most of them are held): "
        + (
            f"{sum(1 for r in rows if r['object_class'] == 'soft' and r['max_fmax_n'] < 0.45)}, "
            f"dropped {sum(1 for r in rows if r['object_class'] == 'soft' and r['max_fmax_n'] < 0.45 and r['outcome'] == 'dropped')}, "
            f"not lifted {sum(1 for r in rows if r['object_class'] == 'soft' and r['max_fmax_n'] < 0.45 and r['outcome'] == 'not lifted')}"
        ),
        "- every emergency stop: "
        + (
            ", ".join(
                sorted(
                    {f"{r['object_class']} objects at R9 (F2 + margin)" for r in rows if r["estop"]}
                )
            )
            or "none"
        )
        + " — a rigid object couples the two fingers' stops: `control.couple_stops` (docs/twin.md)",
        "",
        "## Drops by mass and friction (dropped / lifted+dropped)",
        "",
    ]
    mass_labels = [_bin(v, MASS_BINS_G) for v in (3, 20, 45, 80, 120)]
    mu_labels = [_bin(v, MU_BINS) for v in (0.4, 0.7, 1.0, 1.3)]
    out.append("| mass g \\ μ_s | " + " | ".join(mu_labels) + " |")
    out.append("|---|" + "---|" * len(mu_labels))
    for ml in mass_labels:
        cells = []
        for ul in mu_labels:
            sel = [
                r
                for r in rows
                if _bin(r["object"]["mass_g"], MASS_BINS_G) == ml
                and _bin(r["object"]["friction_static"], MU_BINS) == ul
                and r["outcome"] in ("lifted", "dropped")
            ]
            d = sum(r["outcome"] == "dropped" for r in sel)
            cells.append(f"{d}/{len(sel)}" if sel else "–")
        out.append(f"| {ml} | " + " | ".join(cells) + " |")
    out += ["", "## Misclassified or unclassified objects with a clear reference ΔF", ""]
    bad = [r for r in judged if r not in right]
    if not bad:
        out.append("None.")
    else:
        out.append("| seed | shape | k N/mm | mass g | μ_s | ΔF ref N | class | outcome |")
        out.append("|---|---|---|---|---|---|---|---|")
        for r in bad:
            o = r["object"]
            out.append(
                f"| {r['seed']} | {o['shape']} | {o['stiffness_n_mm']:.3g} | {o['mass_g']:.0f} | "
                f"{o['friction_static']:.2f} | {r['delta_f_ref_n']:.3f} | {r['object_class']} | {r['outcome']} |"
            )
    return "\n".join(out) + "\n"


def _median(values: list[float]) -> str:
    v = sorted(x for x in values if x is not None)
    if not v:
        return "–"
    m = v[len(v) // 2] if len(v) % 2 else (v[len(v) // 2 - 1] + v[len(v) // 2]) / 2
    return f"{m:.1f} s"


def comparison(on: list[dict], off: list[dict]) -> str:
    """The same objects with and without `control.grip_adaptation`, side by side."""

    def count(rows: list[dict], sel, outcome: str) -> int:
        return sum(1 for r in rows if sel(r) and r["outcome"] == outcome)

    groups = (
        ("holdable soft/medium (thin wall)", lambda r: r["holdable"] and _thin(r)),
        ("not holdable", lambda r: not r["holdable"]),
        ("hard (ΔF reads hard: no crush force)", lambda r: not _thin(r)),
    )
    out = [
        "## With and without `control.grip_adaptation`",
        "",
        "The same objects, seeds and script; crush forces as drawn by `random_objects` "
        "(walls < 1 N/mm whose reference ΔF reads soft: log-uniform 1.5–8 N side force per "
        "fingertip, never more "
        "than the force that folds the wall in by a quarter of its width). *Holdable*: "
        "m·g / (2 μ_s) below the crush force — the twin knows both. What this shows: "
        "docs/twin.md, item 6. The command also writes every row of both runs to a `.json` beside its output.",
        "",
        "| objects | n | lifted off / on | dropped off / on | crushed off / on "
        "| not lifted off / on |",
        "|---|---|---|---|---|---|",
    ]
    for label, sel in groups:
        n = sum(1 for r in on if sel(r))
        cells = [
            f"{count(off, sel, k)} / {count(on, sel, k)}"
            for k in ("lifted", "dropped", "crushed", "not lifted")
        ]
        out.append(f"| {label} | {n} | " + " | ".join(cells) + " |")
    very = lambda r: r["object"]["stiffness_n_mm"] < VERY_SOFT_BELOW_N_MM  # noqa: E731
    out += [
        "",
        f"- emergency stops off / on: {sum(r['estop'] for r in off)} / "
        f"{sum(r['estop'] for r in on)}",
        f"- median time from contact to hold, very soft walls (< {VERY_SOFT_BELOW_N_MM:g} "
        f"N/mm, {sum(1 for r in on if very(r))} objects): off "
        f"{_median([r['time_to_hold_s'] for r in off if very(r)])}, on "
        f"{_median([r['time_to_hold_s'] for r in on if very(r)])}; never held within the "
        f"run: off {sum(1 for r in off if very(r) and r['time_to_hold_s'] is None)}, on "
        f"{sum(1 for r in on if very(r) and r['time_to_hold_s'] is None)}",
        f"- median time from contact to hold, all soft/medium: off "
        f"{_median([r['time_to_hold_s'] for r in off if _thin(r)])}, on "
        f"{_median([r['time_to_hold_s'] for r in on if _thin(r)])}",
        f"- grip at a squeeze limit and short of margin (`grip_ceiling` reported), on: "
        f"{sum(r['grip_ceiling'] for r in on)}",
        "- reverse probes (a load-phase plateau at a squeeze limit, the lift lowered "
        "0.15 mm: `grip_probe`), on: " + _probes(on),
        "- lift abandoned because the load needs more grip than the squeeze limits allow "
        "(`grip_limit` reported), on: "
        + _limits([r for r in on if r.get("grip_limit")])
        + f"; of them holdable by the twin's truth: "
        f"{sum(1 for r in on if r.get('grip_limit') and r['holdable'])}",
        "",
    ]
    bad = [
        (a, b)
        for a, b in zip(off, on, strict=True)
        if b["holdable"] and _thin(b) and b["outcome"] != "lifted"
    ]
    if bad:
        out += [
            "Holdable objects not lifted with grip adaptation:",
            "",
            "| seed | shape | k N/mm | mass g | μ_s | crush N | needed N | off | on | reported |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for a, b in bad:
            o = b["object"]
            out.append(
                f"| {b['seed']} | {o['shape']} | {o['stiffness_n_mm']:.3g} | {o['mass_g']:.0f} "
                f"| {o['friction_static']:.2f} | {o['crush_force_n']:.2f} "
                f"| {b['needed_grip_n']:.2f} | {a['outcome']} | {b['outcome']} "
                f"| {b.get('grip_limit') or '–'} |"
            )
        out.append("")
    return "\n".join(out)


def _probes(rows: list[dict]) -> str:
    verdicts = [(r, v.split(":")[0]) for r in rows for v in r.get("grip_probe", [])]
    carried = [r for r, v in verdicts if v == "carried"]
    sliding = [r for r, v in verdicts if v == "sliding"]
    lifted = sum(r["outcome"] == "lifted" for r in carried)
    dropped = sum(r["outcome"] == "dropped" for r in carried)
    truth = sum(r["holdable"] for r in sliding)
    return (
        f"{len(verdicts)}; carried {len(carried)} (lifted {lifted}, dropped {dropped}), "
        f"sliding {len(sliding)} (the lift abandoned: `grip_limit`; holdable by the twin's "
        f"truth {truth})"
    )


def _limits(rows: list[dict]) -> str:
    by: dict[str, int] = {}
    for r in rows:
        by[r["grip_limit"]] = by.get(r["grip_limit"], 0) + 1
    detail = ", ".join(f"{k} {v}" for k, v in sorted(by.items()))
    return f"{len(rows)}" + (f" ({detail})" if detail else "")


def _thin(r: dict) -> bool:
    return r["object"]["crush_force_n"] is not None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--paper-rules", action="store_true", help="distinguish_at_stop: false")
    ap.add_argument(
        "--no-compare",
        action="store_true",
        help="only grip_adaptation on (default: also off, side by side)",
    )
    ap.add_argument("--out", type=Path, required=True, help="markdown file to write")
    ap.add_argument("--from-json", type=Path, help="rewrite the table from a previous run's JSON")
    a = ap.parse_args(argv)
    if a.from_json:
        rows = json.loads(a.from_json.read_text())
    else:
        rows = run_sweep(a.n, a.seed, a.processes, not a.paper_rules, True)
        if not a.no_compare:
            rows += run_sweep(a.n, a.seed, a.processes, not a.paper_rules, False)
    on = [r for r in rows if r.get("grip_adaptation", True)]
    off = [r for r in rows if not r.get("grip_adaptation", True)]
    text = markdown(on)
    if off:
        text += "\n" + comparison(on, off)
    a.out.write_text(text)
    a.out.with_suffix(".json").write_text(json.dumps(rows, indent=0) + "\n")
    print(a.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
