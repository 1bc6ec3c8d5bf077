"""When a platoon of the platoon methods crosses: its green window, its cut, its terminal speed.

:class:`PlatoonTiming` holds the timing rules of docs/methods.md ("Whole-platoon timing",
"Green-capacity split", "Green-start margin") as the closed-loop methods apply them to SUMO's
vehicles: which green a platoon is planned into (eq. 22's window, from the lead's earliest arrival
and the predicted vehicle ahead), how many of its members that green takes (the rest are cut and
wait for a later green), the terminal speed of a platoon without guided vehicles, and the two rules
that outlive a platoon: the rest of a cut platoon waits for a green after the one it was cut from,
and a trailing CAV that leads again keeps the green its platoon carried it in.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Mapping

from cloud_coordinator import AheadTrajectory, SignalWindow
from cloud_coordinator.approach import earliest_arrival_s
from cloud_coordinator.params import Params
from cloud_coordinator.platoon import PlatoonSnapshot
from cloud_coordinator.timing import platoon_green_timing, red_light_margin_s

from controller.methods.prediction import arrival_time, clear_time
from controller.snapshot import CAV

if TYPE_CHECKING:
    from controller.signal import SignalInfo
    from controller.snapshot import SnapshotVehicle

__all__ = ["PlatoonTiming", "WindowChoice"]

#: (eq. 22 window, its start [s], its end [s], members carried, the last member's deadline [s])
WindowChoice = tuple[SignalWindow, float, float, int, float]


class PlatoonTiming:
    """The timing rules of one platoon method (``1+n+1`` or ``1+n``) with its options.

    ``v_star_mps``: eq. 13's equilibrium speed; ``headway_time_s``: d*/v*, how far apart members
    cross; ``guided_free_speed_mps``: BLOV's free speed, the fastest a guided vehicle approaches;
    ``yellow_pass_s``: how long after its green ends a member may still cross.
    """

    def __init__(self, params: Params, method: str, opts: Mapping[str, Any], v_star_mps: float,
                 headway_time_s: float, guided_free_speed_mps: float, yellow_pass_s: float,
                 start_margin_s: float | None) -> None:
        self.params = params
        self.method = method
        self.whole = opts["platoon_timing"] == "whole"
        self.v_star_mps = float(v_star_mps)
        self.headway_time_s = float(headway_time_s)
        self.guided_free_speed_mps = float(guided_free_speed_mps)
        self.yellow_pass_s = float(yellow_pass_s)
        gap_time = opts["ahead_gap_time_s"]
        self.ahead_gap_time_s: float | None = None if gap_time is None else float(gap_time)
        """Fixed time gap behind the predicted vehicle ahead [s]; None: SUMO's safe gap at v*."""
        self.own_terminal_speed = opts["unguided_terminal_speed"] == "own"
        self.start_margin_s = start_margin_s
        """The lead reaches the line no sooner than this after its green starts [s]; None: the
        red-light margin at the plan's terminal speed (:func:`red_light_margin_s`)."""
        self.cut_from: dict[str, float] = {}
        """Members left out of a platoon by a cut, with the end of the green they were cut from [s]."""
        self.lead_again_until: dict[str, float] = {}
        """Trailing CAVs of ended platoons that may lead the vehicles behind them, with the end of the
        green their platoon carried them in [s]."""

    def forget(self, vehicle_id: str) -> None:
        """A vehicle left the network: no rule holds for it any more."""
        self.cut_from.pop(vehicle_id, None)
        self.lead_again_until.pop(vehicle_id, None)

    def leads_again(self, vehicle_id: str) -> bool:
        """A trailing CAV of an ended platoon that now leads the vehicles behind it."""
        return vehicle_id in self.lead_again_until

    def note_leads_again(self, vehicle_id: str, green_end_s: float) -> None:
        """The trailing CAV ``vehicle_id`` of an ended platoon may lead the vehicles behind it in the
        green that ends at ``green_end_s``."""
        self.lead_again_until[vehicle_id] = green_end_s

    def note_cut(self, vehicle_ids: tuple[str, ...], green_end_s: float) -> None:
        """``vehicle_ids`` were cut from a platoon planned into the green that ends at ``green_end_s``."""
        for vid in vehicle_ids:
            self.cut_from[vid] = green_end_s

    def earliest_arrival_s(self, vehicle: "SnapshotVehicle", cap: float | None = None) -> float:
        """Shortest time [s] for a vehicle to reach the stop line: full a_max up to ``cap`` (default
        the eq. 22 cap, for a controlled CAV).

        Eq. 22 only bounds the average speed; from a low speed a short window can still be out of
        reach with a_max, which would make the OCP's terminal constraint infeasible.
        """
        prm = self.params
        if cap is None:
            cap = min(prm.v_max_mps, 0.5 * (prm.v_max_mps + self.v_star_mps))
        return earliest_arrival_s(float(vehicle.dist_to_stop_m), float(vehicle.speed_mps), cap,
                                  prm.a_max_mps2)

    def terminal_speed(self, psnap: PlatoonSnapshot, lead_speed_mps: float) -> float | None:
        """The terminal speed of a platoon without guided vehicles under ``unguided_terminal_speed``
        "own" [m/s]: its lead's own (``lead_speed_mps``) within [v*, v_max]; None (eq. 13's v*)
        otherwise."""
        if psnap.guided or not self.own_terminal_speed:
            return None
        # nobody to guide: eq. 13's v* is the guided HDVs' equilibrium; a plan to it only
        # slowed lone CAVs from their own speed (+2 s in the CZ, +2.5 g per trip, flows)
        return min(max(self.v_star_mps, lead_speed_mps), float(self.params.v_max_mps))

    def start_margin_for(self, terminal_speed_mps: float | None, step_length_s: float,
                         decel_mps2: float | None = None) -> float:
        """The green-start margin of a plan to ``terminal_speed_mps`` (None: v*) [s] for a lead whose
        vType brakes at ``decel_mps2`` in SUMO (None: the model's |a_min|)."""
        if self.start_margin_s is not None:
            return self.start_margin_s
        v = self.v_star_mps if terminal_speed_mps is None else terminal_speed_mps
        return red_light_margin_s(v, self.params, step_length_s, decel_mps2=decel_mps2)

    def window(self, now_s: float, lead: "SnapshotVehicle", ahead: AheadTrajectory | None,
               members: "list[SnapshotVehicle]", info: "SignalInfo | None",
               start_margin_s: float = 0.0) -> WindowChoice | None:
        """(eq. 22 window, its start and end, members carried, tail deadline) for the platoon
        ``members`` (lead first) with the lead's signal ``info``; None without a green to plan into.
        ``start_margin_s``: the lead reaches the line no sooner than this after a green that has not
        started yet (``green_start_margin_s``, with "whole" timing).

        ``platoon_timing`` "whole": :func:`cloud_coordinator.timing.platoon_green_timing` (the lead
        arrives early enough for the last member to clear the green; a green that cannot take the
        whole platoon takes what fits; docs/methods.md). "lead": the first green ending after the
        lead's earliest arrival, whatever the platoon behind it.
        """
        if info is None or not info.windows:
            return None
        now = now_s                     # short: the expressions below read as the formulas
        earliest = now + self.earliest_arrival_s(lead)
        if ahead is not None:
            if self.ahead_gap_time_s is None:
                # arrive at v* no sooner than SUMO's safe gap behind the vehicle ahead allows
                earliest = max(earliest, clear_time(ahead, self.v_star_mps, self.params))
            else:
                arrival = arrival_time(ahead.t_s, ahead.position_m, ahead.speed_mps)
                earliest = max(earliest, arrival + self.ahead_gap_time_s)
        windows = list(info.windows)
        after = self.cut_from.get(lead.id)
        if after is not None:
            # the rest of a cut platoon waits for a green after the one it was cut from
            windows = [w for w in windows if w[0] >= after - 1e-6]
            if not windows:
                return None
        until = self.lead_again_until.get(lead.id)
        if until is not None:
            # a trailing CAV leading again keeps the green its platoon carried it in
            windows = [w for w in windows if w[0] < until]
            if not windows:
                return None
        whole = self.whole
        # a member cannot arrive before its own fastest approach: a controlled CAV up to the eq. 22 cap,
        # a guided vehicle up to BLOV's free speed (2p - 1) v_max
        earliest_s = [earliest] + [
            now + self.earliest_arrival_s(v, None if k == len(members) - 1 and v.kind == CAV
                                          and self.method == "1+n+1" else self.guided_free_speed_mps)
            for k, v in enumerate(members) if k > 0]
        timing = platoon_green_timing(windows, now, earliest_s, self.headway_time_s,
                                      start_margin_s if whole else 0.0,
                                      -self.yellow_pass_s if whole else 0.0)
        if timing is None:              # no window reachable: aim at the last one, late
            g, r = windows[-1]
            g, r, carried, deadline = max(g, earliest), max(r, earliest + 1.0), len(members), math.nan
        elif whole:
            g, r, carried = timing.lead_earliest_s, timing.lead_latest_s, timing.members
            deadline = timing.tail_deadline_s
        else:
            g, r, carried, deadline = timing.lead_earliest_s, timing.red_start_s, len(members), math.nan
        if g <= now + 1e-9:
            # green now: SignalWindow wants the red start first and the next green after it
            nxt = [w for w in windows if w[0] > r]
            next_green = nxt[0][0] if nxt else r + (info.cycle_s or 60.0) / 2
            window = SignalWindow(next_green, r, info.cycle_s)
        else:
            window = SignalWindow(g, r, info.cycle_s)
        return window, g, r, carried, deadline

    def cut(self, psnap: PlatoonSnapshot, carried: int) -> PlatoonSnapshot:
        """The first ``carried`` members of a platoon (green-capacity split); a CAV that ends the
        cut part is its trailing CAV (1+n+1)."""
        kept = psnap.vehicles[:carried]
        if self.method == "1+n+1" and len(kept) >= 2 and kept[-1].is_cav:
            return PlatoonSnapshot(kept[0], kept[1:-1], kept[-1])
        return PlatoonSnapshot(kept[0], kept[1:], None)
