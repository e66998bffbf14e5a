"""The pickcell state machine as an explicit transition table.

Each state has an *activity* (in :class:`laserkit.apps.pickcell.PickCell`) that does the work of
the state (poll the sensor, plan, move, grip, ...) and returns exactly one :class:`Event`; the
table maps ``(state, event)`` to the next state and a named *action* run on the transition
(enqueue a piece, reject it with a reason, mark it placed, count a retry). Decisions that depend
on data are made by the activities and show up as distinct events (``QUEUED`` / ``QUEUE_EMPTY``),
so the table itself has no guards and can be checked and drawn.

The table covers **every** ``(state, event)`` pair: a pair is either a :class:`Transition` or
:data:`IGNORE` (stay, do nothing: the state's activity never produces that event).
:data:`ACTIVITY_EVENTS` lists the events each activity can produce; every one of them must have a
real transition (checked by :func:`check_table` and the tests). :func:`mermaid` draws the table
for docs/pickcell.md.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "State",
    "Event",
    "Transition",
    "IGNORE",
    "TRANSITIONS",
    "ACTIVITY_EVENTS",
    "ACTIONS",
    "transition_table",
    "check_table",
    "mermaid",
]


class State(enum.Enum):
    """States of the cell."""

    WAIT = "wait for pieces"
    SCAN = "poll the profiler"
    MEASURE = "check a measured piece"
    SELECT = "plan the next pick"
    APPROACH = "move above the intercept"
    TRACK = "wait for the piece"
    DESCEND = "move down onto the piece"
    GRIP = "close the gripper"
    RETREAT = "lift empty, open"
    LIFT = "lift the piece"
    VERIFY = "check the grip"
    TO_PLACE = "move to the place pose"
    RELEASE = "open the gripper"
    RETURN = "move back to the ready pose"
    FAULT = "recover the devices"
    PARK = "move home"
    DRAIN = "devices failed, reject what still comes"
    STOPPED = "stopped"


class Event(enum.Enum):
    """Outcomes of the activities."""

    TICK = "waited one poll period"
    FINISHED = "stop condition reached"
    SCAN_NEW = "sensor reported pieces or failures"
    SCAN_NONE = "nothing new from the sensor"
    ACCEPTED = "piece fits the gripper"
    TOO_BIG = "piece longer than the gripper opens"
    TOO_SMALL = "piece shorter than the gripper closes"
    UNMEASURED = "sensor could not measure the piece"
    INTAKE_DONE = "all new measurements handled"
    PLAN_OK = "intercept found"
    WINDOW_PASSED = "the piece cannot be reached before the pick window ends"
    QUEUE_EMPTY = "no piece waiting"
    MOVE_DONE = "the robot reports the motion done"
    UNREACHABLE = "the controller refuses the target"
    DEVICE_FAULT = "a device failed after its retries"
    AT_INTERCEPT = "time to descend"
    LATE = "the robot would be (or was) late for the piece"
    GRIPPED = "the jaws stalled on the piece"
    GRIP_MISSED = "the jaws closed on nothing"
    RETRY = "attempts left: plan again"
    GIVE_UP = "no attempts left"
    SETTLED = "the piece already has its outcome"
    HOLDING = "still holding after the lift"
    DROPPED = "the piece slipped out"
    RELEASED = "the gripper opened at the place pose"
    RECOVERED = "the devices answer again"
    ABORT = "the devices cannot be recovered"


@dataclass(frozen=True)
class Transition:
    """Next state and the name of the action run on the transition (see :data:`ACTIONS`)."""

    target: State
    action: str = "none"


IGNORE = Transition(State.STOPPED, "ignore")
"""Marker for a pair that is explicitly ignored (stay in the state, do nothing)."""

ACTIONS: dict[str, str] = {
    "none": "nothing",
    "ignore": "event ignored in this state",
    "enqueue": "give the piece an id and queue it in belt order",
    "reject_too_big": "reject: too long for the gripper (before any motion)",
    "reject_too_small": "reject: too short for the gripper (before any motion)",
    "reject_unmeasured": "reject: the sensor could not measure it",
    "reject_window": "reject: passed the pick window",
    "reject_unreachable": "reject: outside the robot's workspace",
    "reject_grip_failed": "reject: grip failed after the allowed attempts",
    "reject_dropped": "reject: slipped out of the gripper during the lift",
    "reject_device": "reject the current piece: device failure",
    "reject_all_device": "reject every queued piece: device failure, cell stopped",
    "reject_stopped": "reject newly reported pieces: the cell has stopped",
    "count_replan": "count a retry of the current piece (late)",
    "count_grip_miss": "count a failed grasp of the current piece",
    "mark_placed": "the current piece is placed",
}
"""Every action name with what it does."""

_S, _E, _T = State, Event, Transition

TRANSITIONS: dict[tuple[State, Event], Transition] = {
    (_S.WAIT, _E.TICK): _T(_S.SCAN),
    (_S.WAIT, _E.FINISHED): _T(_S.PARK),
    (_S.SCAN, _E.SCAN_NEW): _T(_S.MEASURE),
    (_S.SCAN, _E.SCAN_NONE): _T(_S.SELECT),
    (_S.MEASURE, _E.ACCEPTED): _T(_S.MEASURE, "enqueue"),
    (_S.MEASURE, _E.TOO_BIG): _T(_S.MEASURE, "reject_too_big"),
    (_S.MEASURE, _E.TOO_SMALL): _T(_S.MEASURE, "reject_too_small"),
    (_S.MEASURE, _E.UNMEASURED): _T(_S.MEASURE, "reject_unmeasured"),
    (_S.MEASURE, _E.INTAKE_DONE): _T(_S.SELECT),
    (_S.SELECT, _E.PLAN_OK): _T(_S.APPROACH),
    (_S.SELECT, _E.WINDOW_PASSED): _T(_S.SCAN, "reject_window"),
    (_S.SELECT, _E.QUEUE_EMPTY): _T(_S.WAIT),
    (_S.APPROACH, _E.MOVE_DONE): _T(_S.TRACK),
    (_S.APPROACH, _E.UNREACHABLE): _T(_S.SCAN, "reject_unreachable"),
    (_S.APPROACH, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.TRACK, _E.AT_INTERCEPT): _T(_S.DESCEND),
    (_S.TRACK, _E.LATE): _T(_S.SELECT, "count_replan"),
    (_S.DESCEND, _E.MOVE_DONE): _T(_S.GRIP),
    (_S.DESCEND, _E.LATE): _T(_S.RETREAT, "count_replan"),
    (_S.DESCEND, _E.UNREACHABLE): _T(_S.RETREAT, "reject_unreachable"),
    (_S.DESCEND, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.GRIP, _E.GRIPPED): _T(_S.LIFT),
    (_S.GRIP, _E.GRIP_MISSED): _T(_S.RETREAT, "count_grip_miss"),
    (_S.GRIP, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.RETREAT, _E.RETRY): _T(_S.SELECT),
    (_S.RETREAT, _E.GIVE_UP): _T(_S.SCAN, "reject_grip_failed"),
    (_S.RETREAT, _E.SETTLED): _T(_S.SCAN),
    (_S.RETREAT, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.LIFT, _E.MOVE_DONE): _T(_S.VERIFY),
    (_S.LIFT, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.VERIFY, _E.HOLDING): _T(_S.TO_PLACE),
    (_S.VERIFY, _E.DROPPED): _T(_S.SCAN, "reject_dropped"),
    (_S.VERIFY, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.TO_PLACE, _E.MOVE_DONE): _T(_S.RELEASE),
    (_S.TO_PLACE, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.RELEASE, _E.RELEASED): _T(_S.RETURN, "mark_placed"),
    (_S.RELEASE, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.RETURN, _E.MOVE_DONE): _T(_S.SCAN),
    (_S.RETURN, _E.DEVICE_FAULT): _T(_S.FAULT),
    (_S.FAULT, _E.RECOVERED): _T(_S.SCAN, "reject_device"),
    (_S.FAULT, _E.ABORT): _T(_S.DRAIN, "reject_all_device"),
    (_S.PARK, _E.MOVE_DONE): _T(_S.STOPPED),
    (_S.PARK, _E.DEVICE_FAULT): _T(_S.STOPPED),
    (_S.DRAIN, _E.SCAN_NEW): _T(_S.DRAIN, "reject_stopped"),
    (_S.DRAIN, _E.TICK): _T(_S.DRAIN),
    (_S.DRAIN, _E.FINISHED): _T(_S.STOPPED),
}
"""The real transitions; every other pair is :data:`IGNORE` (see :func:`transition_table`)."""

ACTIVITY_EVENTS: dict[State, frozenset[Event]] = {
    _S.WAIT: frozenset({_E.TICK, _E.FINISHED}),
    _S.SCAN: frozenset({_E.SCAN_NEW, _E.SCAN_NONE}),
    _S.MEASURE: frozenset({_E.ACCEPTED, _E.TOO_BIG, _E.TOO_SMALL, _E.UNMEASURED, _E.INTAKE_DONE}),
    _S.SELECT: frozenset({_E.PLAN_OK, _E.WINDOW_PASSED, _E.QUEUE_EMPTY}),
    _S.APPROACH: frozenset({_E.MOVE_DONE, _E.UNREACHABLE, _E.DEVICE_FAULT}),
    _S.TRACK: frozenset({_E.AT_INTERCEPT, _E.LATE}),
    _S.DESCEND: frozenset({_E.MOVE_DONE, _E.LATE, _E.UNREACHABLE, _E.DEVICE_FAULT}),
    _S.GRIP: frozenset({_E.GRIPPED, _E.GRIP_MISSED, _E.DEVICE_FAULT}),
    _S.RETREAT: frozenset({_E.RETRY, _E.GIVE_UP, _E.SETTLED, _E.DEVICE_FAULT}),
    _S.LIFT: frozenset({_E.MOVE_DONE, _E.DEVICE_FAULT}),
    _S.VERIFY: frozenset({_E.HOLDING, _E.DROPPED, _E.DEVICE_FAULT}),
    _S.TO_PLACE: frozenset({_E.MOVE_DONE, _E.DEVICE_FAULT}),
    _S.RELEASE: frozenset({_E.RELEASED, _E.DEVICE_FAULT}),
    _S.RETURN: frozenset({_E.MOVE_DONE, _E.DEVICE_FAULT}),
    _S.FAULT: frozenset({_E.RECOVERED, _E.ABORT}),
    _S.PARK: frozenset({_E.MOVE_DONE, _E.DEVICE_FAULT}),
    _S.DRAIN: frozenset({_E.SCAN_NEW, _E.TICK, _E.FINISHED}),
    _S.STOPPED: frozenset(),
}
"""The events each state's activity can return."""


def transition_table() -> dict[tuple[State, Event], Transition]:
    """The complete table: every ``(state, event)`` pair, :data:`IGNORE` where nothing happens."""
    return {(s, e): TRANSITIONS.get((s, e), IGNORE) for s in State for e in Event}


def check_table() -> list[str]:
    """Consistency problems of the table (empty when it is sound).

    Checks: every event an activity can produce has a real transition; no real transition is
    unreachable (its event is produced by the state's activity); every action is known; every
    state but STOPPED has a way out; STOPPED is reachable from every state.
    """
    problems: list[str] = []
    for s in State:
        for e in ACTIVITY_EVENTS[s]:
            if (s, e) not in TRANSITIONS:
                problems.append(f"{s.name} can produce {e.name} but has no transition for it")
    for (s, e), t in TRANSITIONS.items():
        if e not in ACTIVITY_EVENTS[s]:
            problems.append(f"transition {s.name} --{e.name}--> {t.target.name} can never fire")
        if t.action not in ACTIONS or t.action == "ignore":
            problems.append(f"transition {s.name} --{e.name}--> uses unknown action {t.action!r}")
    succ: dict[State, set[State]] = {s: set() for s in State}
    for (s, _), t in TRANSITIONS.items():
        succ[s].add(t.target)
    for s in State:
        if s is not State.STOPPED and not succ[s] - {s}:
            problems.append(f"{s.name} has no way out")
        seen, todo = {s}, [s]
        while todo:
            for n in succ[todo.pop()]:
                if n not in seen:
                    seen.add(n)
                    todo.append(n)
        if State.STOPPED not in seen:
            problems.append(f"STOPPED cannot be reached from {s.name}")
    return problems


def mermaid() -> str:
    """The table as a mermaid ``stateDiagram-v2`` (ignored pairs left out)."""
    lines = ["stateDiagram-v2", "    [*] --> WAIT"]
    for s in State:
        lines.append(f"    {s.name} : {s.name} ({s.value})")
    for (s, e), t in TRANSITIONS.items():
        label = e.name if t.action == "none" else f"{e.name} / {t.action}"
        lines.append(f"    {s.name} --> {t.target.name} : {label}")
    lines.append("    STOPPED --> [*]")
    return "\n".join(lines) + "\n"
