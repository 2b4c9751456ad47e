"""Evaluation gates for CI: `--fail-under AP50=0.30,AP=0.2` on one report, `--max-drop AP=0.01` between two.

A gate names one of the 12 COCO statistics (STAT_NAMES) and a bound in [0, 1]. `fail_under` passes when the metric
is at least the bound; `max_drop` passes when the new value is at most `bound` below the base value. An undefined
metric (pycocotools' -1: no counted ground truth) fails every gate on it: a gate that cannot be checked is not passed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from pointglip_data.errors import UsageError
from pointglip_data.evaluate.summary import STAT_NAMES

GateKind = Literal["fail_under", "max_drop"]
OPTION_OF_KIND: dict[str, str] = {"fail_under": "--fail-under", "max_drop": "--max-drop"}


@dataclass(frozen=True)
class Gate:
    """metric: a STAT_NAMES entry; bound: the least value (fail_under) or the largest allowed drop (max_drop)."""

    kind: GateKind
    metric: str
    bound: float

    @property
    def name(self) -> str:
        """`AP50 >= 0.3` / `AP drop <= 0.01`: the gate as a person reads it (the JUnit test case's name)."""
        return (
            f"{self.metric} >= {self.bound:g}" if self.kind == "fail_under" else f"{self.metric} drop <= {self.bound:g}"
        )


@dataclass(frozen=True)
class GateResult:
    """One gate checked: value (the metric, or for max_drop the new value), base (max_drop only), passed, and a
    one-line reason."""

    gate: Gate
    value: float | None
    base: float | None
    passed: bool
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.gate.kind,
            "metric": self.gate.metric,
            "bound": self.gate.bound,
            "value": self.value,
            "base": self.base,
            "passed": self.passed,
            "message": self.message,
        }


def parse_gates(text: str | None, kind: GateKind, metrics: tuple[str, ...] = STAT_NAMES) -> tuple[Gate, ...]:
    """`"AP50=0.30,AP=0.2"` -> gates, in the given order; UsageError (one line naming the option and the entry) for
    an unknown metric, a missing or non-numeric bound, a bound outside [0, 1] or a metric named twice."""
    if text is None:
        return ()
    option = OPTION_OF_KIND[kind]
    gates: list[Gate] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        metric, sep, value = (part.strip() for part in item.partition("="))
        if not sep:
            raise UsageError(f"{option}: '{item}' is not METRIC=VALUE (e.g. {option} AP50=0.30)")
        if metric not in metrics:
            raise UsageError(f"{option}: unknown metric '{metric}' (metrics: {', '.join(metrics)})")
        try:
            bound = float(value)
        except ValueError:
            raise UsageError(f"{option}: '{item}': '{value}' is not a number") from None
        if not (0.0 <= bound <= 1.0) or math.isnan(bound):
            raise UsageError(f"{option}: '{item}': {value} is outside [0, 1] (metrics are fractions, AP50 0.30)")
        if any(g.metric == metric for g in gates):
            raise UsageError(f"{option}: '{metric}' is named twice")
        gates.append(Gate(kind=kind, metric=metric, bound=bound))
    if not gates:
        raise UsageError(f"{option}: no gate given (e.g. {option} AP50=0.30)")
    return tuple(gates)


def check_fail_under(gates: tuple[Gate, ...], summary: Mapping[str, float]) -> tuple[GateResult, ...]:
    """Each `fail_under` gate against a report's summary (metric -> value, -1 for undefined)."""
    out = []
    for g in gates:
        v = summary[g.metric]
        if v < 0:
            out.append(GateResult(g, None, None, False, f"{g.metric} is undefined (no counted ground truth)"))
            continue
        ok = v >= g.bound
        rel = ">=" if ok else "<"
        out.append(GateResult(g, v, None, ok, f"{g.metric} {v:.6g} {rel} {g.bound:g}"))
    return tuple(out)


def check_max_drop(
    gates: tuple[Gate, ...], base: Mapping[str, float], new: Mapping[str, float]
) -> tuple[GateResult, ...]:
    """Each `max_drop` gate: passes when new >= base - bound (a rise always passes)."""
    out = []
    for g in gates:
        b, v = base[g.metric], new[g.metric]
        if b < 0 or v < 0:
            out.append(GateResult(g, None if v < 0 else v, None if b < 0 else b, False, f"{g.metric} is undefined"))
            continue
        drop = b - v
        ok = drop <= g.bound + 1e-12  # a drop equal to the bound passes despite the subtraction's rounding
        rel = "<=" if ok else ">"
        out.append(GateResult(g, v, b, ok, f"{g.metric} {b:.6g} -> {v:.6g}: drop {drop:+.6g} {rel} {g.bound:g}"))
    return tuple(out)


def failed_message(results: tuple[GateResult, ...]) -> str | None:
    """One line naming every failed gate (None when all passed): what GateFailedError says."""
    failed = [r for r in results if not r.passed]
    if not failed:
        return None
    options = sorted({OPTION_OF_KIND[r.gate.kind] for r in failed})
    return f"{len(failed)} of {len(results)} gates failed ({', '.join(options)}): " + "; ".join(
        r.message for r in failed
    )
