"""When the servos must stop and rest: a small pure policy, no I/O.

AX-12A servos overheat within tens of minutes of continuous posture changes; pypot's history
has melted servos behind an overheating hook that only logged. So the policy here decides, and
the robot acts on the decision (torque off or hold, refuse moves) until the policy says "ok".

Actions:
- ``"ok"``: carry on.
- ``"cooldown"``: a servo is hotter than the limit, or reports the overheating or overload
  error bit. Rest at least ``min_cooldown_s`` and until every servo is below ``resume_below_c``.
- ``"rest"``: the thesis schedule (section 5.1: runs of 500 iterations, then 10 minutes of
  rest for the servos to cool down), independent of temperatures.

``as_dict()`` (the robot's ``health()["thermal"]``) also forecasts the next forced rest while
moving: the scheduled one (iterations left, at the pace of the recent iterations) or, if sooner,
the hottest servo reaching the limit at its recent rate of warming (a straight line through the
readings of the last ``TREND_WINDOW_S``). None of it changes a decision.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from hardware.errors import ServoFaultError

# Protocol 1.0 status error bits that mean "stop loading this servo".
ERRBIT_OVERHEAT = 0x04
ERRBIT_OVERLOAD = 0x20

Action = Literal["ok", "cooldown", "rest"]
TREND_WINDOW_S = 120.0  # readings the warming rate and the pace are estimated from
MIN_WARMING_C_PER_S = 1e-3  # slower than 3.6 C an hour counts as not warming


@dataclass(frozen=True)
class ThermalDecision:
    """What to do now, why, and the earliest time (same clock as ``now``) to try again."""

    action: Action
    reason: str = ""
    resume_at: float | None = None
    hot: tuple[int, ...] = ()  # servo ids that caused a cooldown

    @property
    def ok(self) -> bool:
        return self.action == "ok"


class RestRequired(ServoFaultError):
    """Raised by a robot's ``move()`` while the guard says cooldown or rest.

    Carries the decision so the loop can show "resting" and come back at ``resume_at``.
    """

    def __init__(self, decision: ThermalDecision) -> None:
        super().__init__(f"{decision.action}: {decision.reason}")
        self.decision = decision


class ThermalGuard:
    """Stateful but pure: feed it readings, it says what to do. Time comes in as ``now``."""

    def __init__(self, temperature_limit_c: float = 60.0, resume_below_c: float = 50.0,
                 min_cooldown_s: float = 120.0, rest_every: int | None = 500,
                 rest_seconds: float = 600.0) -> None:
        if resume_below_c >= temperature_limit_c:
            raise ValueError("resume_below_c must be below temperature_limit_c")
        self.temperature_limit_c = temperature_limit_c
        self.resume_below_c = resume_below_c
        self.min_cooldown_s = min_cooldown_s
        self.rest_every = rest_every
        self.rest_seconds = rest_seconds
        self._current = ThermalDecision("ok")
        self._since: float | None = None  # when the current non-ok episode began
        self._last_rest_iteration = 0
        self.episodes = 0  # how many cooldowns and rests so far, for health()
        # (now, iteration, hottest deg C) of the readings while moving, for the forecast
        self._recent: deque[tuple[float, int, float | None]] = deque()

    @property
    def current(self) -> ThermalDecision:
        """The last decision."""
        return self._current

    def decide(self, temps: Mapping[int, float], error_bits: Mapping[int, int], now: float,
               iteration: int = 0) -> ThermalDecision:
        """One decision from the latest temperatures (deg C) and status error bytes per id.

        ``iteration`` counts the moves so far, for the every-N-iterations rest schedule.
        """
        d = self._decide(temps, error_bits, now, iteration)
        if d.ok:
            self._recent.append((now, iteration, max(temps.values()) if temps else None))
            while self._recent and now - self._recent[0][0] > TREND_WINDOW_S:
                self._recent.popleft()
        else:
            self._recent.clear()  # a rest or cooldown starts the trend anew
        return d

    def _decide(self, temps: Mapping[int, float], error_bits: Mapping[int, int], now: float,
                iteration: int) -> ThermalDecision:
        hot = tuple(sorted(
            {i for i, t in temps.items() if t >= self.temperature_limit_c}
            | {i for i, b in error_bits.items() if b & (ERRBIT_OVERHEAT | ERRBIT_OVERLOAD)}
        ))
        cur = self._current
        if hot:
            # (Re)start or extend a cooldown; a rest in progress becomes a cooldown.
            reasons = []
            for i in hot:
                t = temps.get(i)
                bits = error_bits.get(i, 0)
                what = []
                if t is not None and t >= self.temperature_limit_c:
                    what.append(f"{t:.0f} C >= {self.temperature_limit_c:.0f} C")
                if bits & ERRBIT_OVERHEAT:
                    what.append("overheating bit")
                if bits & ERRBIT_OVERLOAD:
                    what.append("overload bit")
                reasons.append(f"servo {i}: {', '.join(what)}")
            if cur.action != "cooldown":
                self._since = now
                self.episodes += 1
            assert self._since is not None
            return self._set(ThermalDecision("cooldown", "; ".join(reasons),
                                             self._since + self.min_cooldown_s, hot))
        if cur.action == "cooldown":
            assert self._since is not None
            warm = [i for i, t in temps.items() if t >= self.resume_below_c]
            if now < self._since + self.min_cooldown_s or warm:
                why = (f"cooling: servos {warm} not below {self.resume_below_c:.0f} C" if warm
                       else "cooling: minimum cooldown not over")
                return self._set(ThermalDecision("cooldown", why,
                                                 max(now, self._since + self.min_cooldown_s), cur.hot))
            self._last_rest_iteration = iteration  # a cooldown counts as the scheduled rest
            return self._set(ThermalDecision("ok"))
        if cur.action == "rest":
            assert self._since is not None
            if now < self._since + self.rest_seconds:
                return cur
            self._last_rest_iteration = iteration
            return self._set(ThermalDecision("ok"))
        if self.rest_every and iteration - self._last_rest_iteration >= self.rest_every:
            self._since = now
            self.episodes += 1
            return self._set(ThermalDecision(
                "rest", f"scheduled rest after {self.rest_every} iterations",
                now + self.rest_seconds))
        return self._set(ThermalDecision("ok"))

    def _set(self, d: ThermalDecision) -> ThermalDecision:
        self._current = d
        return d

    def next_rest(self) -> dict[str, object]:
        """The forecast of the next forced rest, as of the last reading: ``next_rest_in_s``
        (None when no rest is due or the pace is not known yet), ``next_rest_in_iterations``
        (the schedule's), ``next_rest_why`` ("schedule", "temperature" or None: no rest due)."""
        out: dict[str, object] = {"next_rest_in_s": None, "next_rest_in_iterations": None, "next_rest_why": None}
        if not self._current.ok or not self._recent:
            return out
        t1, it1, hot1 = self._recent[-1]
        t0, it0, _ = self._recent[0]
        per_it = (t1 - t0) / (it1 - it0) if it1 > it0 else None
        candidates: list[tuple[float | None, str]] = []
        if self.rest_every:
            left = max(0, self.rest_every - (it1 - self._last_rest_iteration))
            out["next_rest_in_iterations"] = left
            candidates.append((left * per_it if per_it is not None else None, "schedule"))
        pts = [(t, h) for t, _, h in self._recent if h is not None]
        if len(pts) >= 3 and hot1 is not None and pts[-1][0] - pts[0][0] > 0:
            mt = sum(t for t, _ in pts) / len(pts)
            mh = sum(h for _, h in pts) / len(pts)
            var = sum((t - mt) ** 2 for t, _ in pts)
            slope = sum((t - mt) * (h - mh) for t, h in pts) / var if var > 0 else 0.0
            if slope > MIN_WARMING_C_PER_S:
                candidates.append((max(0.0, (self.temperature_limit_c - hot1) / slope), "temperature"))
        if not candidates:
            return out
        known = [c for c in candidates if c[0] is not None]
        secs, why = min(known, key=lambda c: c[0]) if known else candidates[0]  # type: ignore[arg-type,return-value]
        out["next_rest_in_s"], out["next_rest_why"] = secs, why
        return out

    def as_dict(self) -> dict[str, object]:
        d = self._current
        return {"action": d.action, "reason": d.reason, "resume_at": d.resume_at,
                "hot": list(d.hot), "episodes": self.episodes,
                "limit_c": self.temperature_limit_c, "resume_below_c": self.resume_below_c,
                **self.next_rest()}
