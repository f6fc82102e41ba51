"""The reconstruction node's ``/diagnostics`` status: input rates, successes, failures by kind,
the last reconstruction's figures, the precision in use, and the publishers it cannot hear.

WARN while the newest event (request or input message) failed, or while a publisher on an
input topic cannot reach the node; OK again after a success (the counts and ``last_error``
keep the history).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Mapping

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from physgen_ros.inference.pipeline import Reconstruction

LOG_THROTTLE_S = 5.0  # each failure kind reaches the log at most this often


class NodeStats:
    """What the node counts between statuses, shared by its callbacks, its worker and its
    diagnostics timer (one lock): messages per input, failures per kind, the last error,
    the last successful reconstruction and its latency."""

    def __init__(self, inputs: Iterable[str], throttle_s: float = LOG_THROTTLE_S) -> None:
        self._lock = threading.Lock()
        self.counts = dict.fromkeys(inputs, 0)
        self._rate_prev = (dict(self.counts), time.monotonic())
        self.failures: dict[str, int] = {}
        self._logged: dict[str, float] = {}  # failure kind → when it was last logged
        self._throttle_s = throttle_s
        self.last_error = ""
        self.healthy = True  # the latest request or input conversion succeeded
        self.successes = 0
        self.last: Reconstruction | None = None
        self.last_latency_ms: float | None = None

    def count(self, key: str) -> None:
        with self._lock:
            self.counts[key] += 1

    def fail(self, kind: str, message: str) -> bool:
        """Count a failure; True when this kind is due in the log. Throttled per kind:
        rclpy's throttle is per call site, so one shared throttle let a frequent kind (a bad
        stream) hide every other reason."""
        now = time.monotonic()
        with self._lock:
            self.failures[kind] = self.failures.get(kind, 0) + 1
            self.last_error, self.healthy = f"{kind}: {message}", False
            due = now - self._logged.get(kind, -1e9) >= self._throttle_s
            if due:
                self._logged[kind] = now
        return due

    def succeeded(self, rec: Reconstruction, latency_ms: float) -> None:
        with self._lock:
            self.last, self.last_latency_ms = rec, latency_ms
            self.successes += 1
            self.healthy = True

    def status(
        self, name: str, precision: Mapping[str, str] | None, unheard: Mapping[str, list[str]]
    ) -> DiagnosticStatus:
        """:func:`reconstruction_status` now, with the input rates since the last call."""
        now = time.monotonic()
        with self._lock:
            counts, failures = dict(self.counts), dict(self.failures)
            last, latency, error = self.last, self.last_latency_ms, self.last_error
            healthy, successes = self.healthy, self.successes
        prev, t_prev = self._rate_prev
        self._rate_prev = (counts, now)
        dt = max(now - t_prev, 1e-6)
        rates = {k: (counts[k] - prev[k]) / dt for k in counts}
        return reconstruction_status(name, rates, failures, successes, healthy, error, last,
                                     latency, precision, unheard)


def reconstruction_status(
    name: str,
    rates_hz: Mapping[str, float],
    failures: Mapping[str, int],
    successes: int,
    healthy: bool,
    error: str,
    last: Reconstruction | None,
    latency_ms: float | None,
    precision: Mapping[str, str] | None,
    unheard: Mapping[str, list[str]],
) -> DiagnosticStatus:
    """The node's status: ``rates_hz`` input → messages per second since the last status,
    ``failures`` kind → count, ``error`` the last failure, ``last`` / ``latency_ms`` the last
    successful reconstruction, ``precision`` its ``precision_report`` (None: not configured),
    ``unheard`` input → the publishers that cannot reach it."""
    status = DiagnosticStatus(name=name, hardware_id="physgen_ros")
    status.level = DiagnosticStatus.OK if healthy else DiagnosticStatus.WARN
    if not healthy:
        status.message = error
    else:
        status.message = "ready" if last is None else "last reconstruction ok"
    values = {f"rate_{k}_hz": f"{r:.1f}" for k, r in rates_hz.items()}
    values.update(
        successes=str(successes),
        failures_total=str(sum(failures.values())),
        last_error=error,
    )
    values.update({f"failures_{k}": str(v) for k, v in failures.items()})
    if precision is not None:
        p = precision
        values["precision"] = f"{p['resolved']} ({p['requested']}: {p['reason']})"
    if last is not None:
        values.update(
            last_model_version=last.model_version,
            last_latency_ms=f"{latency_ms:.0f}",
            last_energies=str([round(e, 5) for e in last.energies]),
            last_interpenetration_cm3=f"{last.interpenetration_cm3:.3f}",
            last_contact_residual_mm=str(last.contact_residual_mm),
            last_used_touch=str(last.used_touch),
            last_views=str(last.views),
            last_frames_offered=str(len(last.frames)),
        )
    if unheard:
        values.update({f"unheard_{k}": "; ".join(v) for k, v in unheard.items()})
        status.level = DiagnosticStatus.WARN
        note = "publishers it cannot hear on " + ", ".join(unheard)
        status.message = note if healthy else f"{error}; {note}"
    status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    return status


def fusion_summary(rec: Reconstruction, unusable: list[dict]) -> str:
    """One line for the Trigger reply: how many frames were fused and why the others were
    not (grouped by reason)."""
    left = [f for f in rec.frames if not f["fused"]] + list(unusable)
    text = f"{rec.views} view{'s' if rec.views != 1 else ''} fused"
    if not left:
        return text
    reasons: dict[str, int] = {}
    for f in left:
        reasons[f["reason"]] = reasons.get(f["reason"], 0) + 1
    return text + " (left out: " + "; ".join(
        f"{n}× {r}" if n > 1 else r for r, n in reasons.items()) + ")"
