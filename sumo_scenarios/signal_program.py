"""The one home of a traffic light's static program: read from a network file, checked, walked.

- :func:`read_signal_program` reads the ``tlLogic`` SUMO runs for a traffic light (the last one the
  network defines for that id) and the link indices of every incoming lane, into a
  :class:`SignalProgram`;
- :func:`check_phases` refuses what SUMO would reject or the controller cannot use (no phase, a
  duration that is not a number > 0, no green at all), naming the file and the field;
- :func:`walk_green_windows` walks a cyclic phase list from the running phase: the coming green
  windows of one link (pure; :mod:`controller.signal` feeds it from the running simulation);
- :meth:`SignalProgram.intervals` gives the colour of a lane over a time span, for reports and studies.

Green is ``G`` or ``g``; yellow ``y``/``Y`` is not green, so a window ends when the link leaves green.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

from .errors import ScenarioError

__all__ = ["GREEN_STATES", "SignalProgram", "check_phases", "read_signal_program", "walk_green_windows"]

GREEN_STATES = frozenset("Gg")


@dataclass(frozen=True)
class SignalProgram:
    """A static ``tlLogic``: phases (duration [s], state), offset [s] and the link indices of each
    incoming lane (``edge_index`` lane id -> link indices)."""

    tls_id: str
    offset_s: float
    phases: tuple[tuple[float, str], ...]
    links: Mapping[str, tuple[int, ...]]
    program_type: str = "static"

    @property
    def cycle_s(self) -> float:
        return sum(d for d, _ in self.phases)

    def colour(self, lane: str, phase_state: str) -> str:
        """``G`` (green), ``y`` (yellow) or ``r`` (red) of ``lane`` in a phase state string."""
        chars = [phase_state[i] for i in self.links.get(lane, ()) if i < len(phase_state)]
        if any(c in GREEN_STATES for c in chars):
            return "G"
        if any(c in "yY" for c in chars):
            return "y"
        return "r"

    def intervals(self, lane: str, t0: float, t1: float) -> list[tuple[float, float, str]]:
        """Merged (start, end, colour) intervals of ``lane`` covering [t0, t1]."""
        cyc = self.cycle_s
        if cyc <= 0 or t1 <= t0:
            return []
        k = math.floor((t0 - self.offset_s) / cyc)
        out: list[tuple[float, float, str]] = []
        t = self.offset_s + k * cyc
        while t < t1:
            for dur, state in self.phases:
                a, b = t, t + dur
                t = b
                if b <= t0 or dur <= 0:
                    continue
                if a >= t1:
                    break
                col = self.colour(lane, state)
                a, b = max(a, t0), min(b, t1)
                if out and out[-1][2] == col and abs(out[-1][1] - a) < 1e-9:
                    out[-1] = (out[-1][0], b, col)
                else:
                    out.append((a, b, col))
        return out

    def green_starts(self, lane: str, t_end: float) -> list[float]:
        """Green starts in [0, t_end) as the recorder sees them (a green running at t = 0 starts at 0)."""
        return [a for a, _b, col in self.intervals(lane, 0.0, t_end) if col == "G"]

    def colour_durations(self, lane: str) -> dict[str, float]:
        """Seconds of green, yellow and red of ``lane`` in one cycle (keys ``G``, ``y``, ``r``)."""
        out = {"G": 0.0, "y": 0.0, "r": 0.0}
        for dur, state in self.phases:
            out[self.colour(lane, state)] += dur
        return out

    def cycle_window(self, k: int) -> tuple[float, float]:
        return (self.offset_s + k * self.cycle_s, self.offset_s + (k + 1) * self.cycle_s)

    def cycle_of(self, t: float) -> int:
        return math.floor((t - self.offset_s) / self.cycle_s + 1e-9)


def check_phases(source: str | Path, tls_id: str, phases: Sequence[tuple[str, str]]) -> None:
    """Refuse a program with no phase, a duration that is not a number > 0, or no green at all.

    ``phases`` are the raw ``(duration, state)`` attribute texts; :class:`ScenarioError` names
    ``source``, the traffic light and the field.
    """
    if not phases:
        raise ScenarioError(f"{source}: traffic light {tls_id!r} has no phases (field 'phase')")
    green = 0.0
    for k, (raw, state) in enumerate(phases):
        try:
            duration = float(raw)
        except ValueError:
            raise ScenarioError(f"{source}: traffic light {tls_id!r} phase {k} has duration {raw!r} "
                                f"(field 'duration')") from None
        if not math.isfinite(duration) or duration <= 0:
            raise ScenarioError(f"{source}: traffic light {tls_id!r} phase {k} has duration {raw!r}, "
                                f"must be > 0 (field 'duration')")
        if any(c in GREEN_STATES for c in state):
            green += duration
    if green <= 0:
        raise ScenarioError(f"{source}: traffic light {tls_id!r} has no green phase (green time 0, "
                            f"field 'state')")


def read_signal_program(net_file: str | Path, tls_id: str) -> SignalProgram:
    """The program SUMO runs for ``tls_id`` (the network's last ``tlLogic`` of that id) and its links.

    Raises :class:`ScenarioError` naming the file for a missing or malformed network, an unknown
    traffic light, or phases :func:`check_phases` refuses.
    """
    net = Path(net_file)
    logic: tuple[str, float, list[tuple[str, str]]] | None = None
    links: dict[str, list[int]] = {}
    try:
        for _ev, el in ET.iterparse(str(net), events=("end",)):
            if el.tag == "tlLogic" and el.get("id") == tls_id:
                phases = [(p.get("duration", ""), p.get("state", "")) for p in el.findall("phase")]
                logic = (el.get("type", "static"), float(el.get("offset", "0") or 0), phases)
            elif el.tag == "connection" and el.get("tl") == tls_id and el.get("linkIndex") is not None:
                lane = f"{el.get('from')}_{el.get('fromLane')}"
                links.setdefault(lane, []).append(int(el.get("linkIndex", "0")))
            if el.tag in ("edge", "tlLogic", "connection", "junction"):
                el.clear()
    except FileNotFoundError:
        raise ScenarioError(f"{net}: no such network file (field 'net-file')") from None
    except OSError as exc:
        raise ScenarioError(f"{net}: cannot read the network file ({exc.strerror or exc}) "
                            f"(field 'net-file')") from None
    except ET.ParseError as exc:
        raise ScenarioError(f"{net}: malformed XML ({exc})") from None
    except ValueError as exc:
        raise ScenarioError(f"{net}: traffic light {tls_id!r}: {exc} (field 'offset' or 'linkIndex')") from None
    if logic is None:
        raise ScenarioError(f"{net}: no traffic light {tls_id!r} (field 'tlLogic')")
    kind, offset, raw = logic
    check_phases(net, tls_id, raw)
    return SignalProgram(tls_id, offset, tuple((float(d), s) for d, s in raw),
                         {k: tuple(sorted(v)) for k, v in links.items()}, kind)


def walk_green_windows(phases: Sequence[tuple[float, str]], current_phase: int, next_switch_s: float,
                       now_s: float, link_index: int, count: int = 3) -> list[tuple[float, float]]:
    """The next ``count`` green windows ``(start, end)`` [s] of a link, walking the cyclic program.

    ``phases`` are ``(duration_s, state)`` pairs; the current phase ends at ``next_switch_s``
    (absolute, as SUMO's ``trafficlight.getNextSwitch`` returns it), the following phases last their
    durations. A window that is green at ``now_s`` starts at ``now_s``.
    """
    if not phases:
        raise ValueError("walk_green_windows: empty phase list")
    if not 0 <= current_phase < len(phases):
        raise ValueError(f"walk_green_windows: current_phase {current_phase} outside 0..{len(phases) - 1}")
    for _, state in phases:
        if not 0 <= link_index < len(state):
            raise ValueError(f"walk_green_windows: link_index {link_index} outside the state {state!r}")
    n = len(phases)
    windows: list[tuple[float, float]] = []
    k = current_phase
    green = phases[k][1][link_index] in GREEN_STATES
    start = now_s if green else math.nan
    t = next_switch_s
    for _ in range((count + 2) * n):
        k = (k + 1) % n
        g = phases[k][1][link_index] in GREEN_STATES
        if g and not green:
            start = t
        elif green and not g:
            windows.append((float(start), float(t)))
            if len(windows) >= count:
                break
        green = g
        t += float(phases[k][0])
    return windows
