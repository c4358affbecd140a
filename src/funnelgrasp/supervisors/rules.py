"""The switching rules, compiled over rows: the funnels', the timetable's and the events'.

A rule decides, for one episode at one sample, which controller runs next.
Its signature (one row)::

    decide(t, estimate, active, memory, params) -> (choice, reason, detail, touch)

``t`` [s] the episode's time, ``estimate`` its estimate ``ξ̂``
(:data:`~funnelgrasp.funnels.estimate.FEATURES`), ``active`` the index of
the running choice (``-1`` before the first), ``memory`` the row's own
floats (:data:`N_RULE_MEMORY`, the rule's to keep: a candidate and since when),
``params`` the rule's settings (a float vector, its own layout). It returns
the index of the choice to switch to (``-1``: keep the running one), a reason
code and a detail for the log (the rule's policy turns them into words), and
what to do with the touch point (:data:`TOUCH_NONE`, :data:`TOUCH_CONFIRM`:
look back for where the contact began, :data:`TOUCH_HERE`: the fingertip now).

:func:`rule_rows` runs a rule over rows; the single policy's ``predict`` and
the batched runner both call it, so a switch happens at the same sample alone
or among many.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from numba.core.registry import CPUDispatcher

__all__ = [
    "APPROACH_CHOICES",
    "N_RULE_MEMORY",
    "REASON_CONFIRMED",
    "REASON_HIGHER",
    "REASON_LEFT_ABOVE",
    "REASON_LEFT_BELOW",
    "REASON_MANIPULATE",
    "REASON_NEAREST",
    "REASON_START",
    "REASON_START_CONTAINS",
    "REASON_TIMETABLE",
    "REASON_TOUCH",
    "TOUCH_CONFIRM",
    "TOUCH_HERE",
    "TOUCH_NONE",
    "Rule",
    "describe_rule",
    "event_decide",
    "funnel_decide",
    "pack_funnel_params",
    "rule_rows",
    "timetable_decide",
]

Array = npt.NDArray[np.float64]

#: what a rule keeps per row
N_RULE_MEMORY = 2
TOUCH_NONE, TOUCH_CONFIRM, TOUCH_HERE = 0, 1, 2
# reason codes (each policy says them in words)
REASON_START = 0  # the episode's first controller
REASON_TIMETABLE = 1
REASON_TOUCH = 2  # the measured touch
REASON_CONFIRMED = 3  # the task confirms the touch
REASON_MANIPULATE = 4  # the task asks for manipulation
REASON_START_CONTAINS = 5  # start: the funnel's domain holds the estimate
REASON_NEAREST = 6  # no domain holds it: the nearest
REASON_LEFT_BELOW = 7  # left the active domain: fall back down the chain
REASON_LEFT_ABOVE = 8  # left it, none below holds: a higher one's does
REASON_HIGHER = 9  # a higher domain held it for the dwell

#: the grasp's controllers, as the timetable and the event rules pick them
APPROACH_CHOICES = ("preshape", "close", "hold", "stabilize", "manipulate")
_PRESHAPE, _CLOSE, _HOLD, _STABILIZE, _MANIPULATE = range(5)
# the estimate's features the event rule reads (FEATURES' order)
_FORCE, _MANIPULATING, _CONFIRMED = 3, 7, 8


@dataclass(frozen=True)
class Rule:
    """A switching rule and its settings (see the module for the signature).

    Attributes:
        name: What the records say decided.
        decide: The rule over one row (compiled: the fast path; plain Python:
            row by row).
        params: Its settings.
        choices: What ``choice`` indexes (funnel or controller names).
    """

    name: str
    decide: Callable[..., tuple[int, int, int, int]]
    params: Array
    choices: tuple[str, ...]

    @property
    def compiled(self) -> bool:
        """Whether the rule is numba-compiled."""
        return isinstance(self.decide, CPUDispatcher)


@numba.njit
def _rule_rows_compiled(
    decide, rows, t, estimate, active, memory, params, choice, reason, detail, touch
):
    for j in range(rows.size):
        i = rows[j]
        choice[j], reason[j], detail[j], touch[j] = decide(
            t[j], estimate[i], active[i], memory[i], params
        )


def rule_rows(
    rule: Rule,
    rows: npt.NDArray[np.intp],
    t: Array,
    estimate: Array,
    active: npt.NDArray[np.int64],
    memory: Array,
) -> tuple[npt.NDArray[np.int64], ...]:
    """``rule`` over rows ``rows`` at times ``t``: ``(choice, reason, detail, touch)``, each ``(k,)``.

    ``estimate``, ``active`` and ``memory`` are every row's (indexed by
    ``rows``); ``memory`` is updated.
    """
    out = [np.empty(rows.size, dtype=np.int64) for _ in range(4)]
    if rule.compiled:
        _rule_rows_compiled(
            rule.decide, rows, t, estimate, active, memory, rule.params, *out
        )
        return tuple(out)
    for j, i in enumerate(rows.tolist()):  # a plain-Python rule: row by row
        decided = rule.decide(
            float(t[j]), estimate[i], int(active[i]), memory[i], rule.params
        )
        for k in range(4):
            out[k][j] = decided[k]
    return tuple(out)


# -- the timetable and the events -------------------------------------------------
@numba.njit(cache=True)
def timetable_decide(t, estimate, active, memory, params):
    """Preshape from 0, close at ``params[0]``, stabilize at ``params[1]``, manipulate at ``params[2]`` [s].

    ``inf`` for a switch that never comes (the approach alone); the
    stabilization counts the fingertip where it begins as the touch point.
    """
    if active < 0:
        return _PRESHAPE, REASON_START, -1, TOUCH_NONE
    if active == _PRESHAPE and t >= params[0]:
        return _CLOSE, REASON_TIMETABLE, -1, TOUCH_NONE
    if active == _CLOSE and t >= params[1]:
        return _STABILIZE, REASON_TIMETABLE, -1, TOUCH_HERE
    if active == _STABILIZE and t >= params[2]:
        return _MANIPULATE, REASON_TIMETABLE, -1, TOUCH_NONE
    return -1, -1, -1, TOUCH_NONE


@numba.njit(cache=True)
def event_decide(t, estimate, active, memory, params):
    """Preshape, close at ``params[0]`` [s]; then the events, never back.

    At the first measured touch (the filtered force above ``params[1]`` [N])
    the hold, the touch point looked back for; when the task confirms the
    touch, the stabilization; when it asks for manipulation, the manipulation.
    """
    if active < 0:
        return _PRESHAPE, REASON_START, -1, TOUCH_NONE
    if active == _PRESHAPE and t >= params[0]:
        return _CLOSE, REASON_TIMETABLE, -1, TOUCH_NONE
    if active in (_PRESHAPE, _CLOSE) and estimate[_FORCE] > params[1]:
        return _HOLD, REASON_TOUCH, -1, TOUCH_CONFIRM
    if active == _HOLD and estimate[_CONFIRMED] > 0.5:
        return _STABILIZE, REASON_CONFIRMED, -1, TOUCH_NONE
    if active in (_HOLD, _STABILIZE) and estimate[_MANIPULATING] > 0.5:
        return _MANIPULATE, REASON_MANIPULATE, -1, TOUCH_NONE
    return -1, -1, -1, TOUCH_NONE


# -- the funnels ----------------------------------------------------------------------
def pack_funnel_params(
    shrunk: tuple[Array, Array, Array, Array],
    margins: Array,
    scale: Array,
    needs_contact: npt.ArrayLike,
    entry_band: float,
    dwell: float,
) -> Array:
    """:func:`funnel_decide`'s settings as one vector.

    Args:
        shrunk: ``(own_low, own_high, entry_low, entry_high)``, each ``(F + 1,
            F, 11)``: row ``a + 1``, column ``k`` is funnel ``k``'s domain
            shrunk by its margin while funnel ``a`` runs (row 0: before any),
            without and with the entry band.
        margins: ``(F + 1, F, 11)``: funnel ``k``'s margin while ``a`` runs.
        scale: The features' scale of a violation ``(11,)``.
        needs_contact: Per funnel, whether its domain holds only contact states.
        entry_band: The entry band [-].
        dwell: The dwell [s].
    """
    count = margins.shape[1]
    return np.concatenate(
        [
            [float(count), float(entry_band), float(dwell)],
            *(np.ravel(table) for table in shrunk),
            np.ravel(margins),
            np.ravel(scale),
            np.asarray(needs_contact, dtype=np.float64),
        ]
    )


@numba.njit(cache=True, inline="always")
def _inside(estimate, low, high):
    """Whether the estimate lies in the box ``[low, high]``."""
    for f in range(estimate.size):  # noqa: SIM110 (numba: no generator in all())
        if not (low[f] <= estimate[f] <= high[f]):
            return False
    return True


@numba.njit(cache=True)
def _violation(estimate, low, high, margin, scale):
    """How far the estimate lies outside ``[low, high]``: its worst bound, in margins.

    Infinite where it violates a bound on a feature without a margin (a
    condition, not a distance: the task asking for manipulation).
    """
    worst = -math.inf
    for f in range(estimate.size):
        slack = min(estimate[f] - low[f], high[f] - estimate[f])
        if slack < 0 and margin[f] == 0 and math.isfinite(slack):
            return math.inf
        worst = max(worst, -slack / scale[f])
    return worst


@numba.njit(cache=True)
def _tightest(estimate, low, high):
    """The feature with the least slack inside ``[low, high]`` (the one that left)."""
    tightest, least = 0, math.inf
    for f in range(estimate.size):
        slack = min(estimate[f] - low[f], high[f] - estimate[f])
        if f == 0 or slack < least:
            tightest, least = f, slack
    return tightest


@numba.njit(cache=True)
def funnel_decide(t, estimate, active, memory, params):
    """The funnels' rule (``FunnelSupervisor``'s module says it in words).

    The highest funnel whose domain holds the estimate at the start; a fall
    back at once when the active domain stops holding it (down the chain, or
    up if none below does); a higher funnel after its domain held the estimate
    with the entry band for the dwell (``memory``: the candidate and since
    when); the nearest domain when none holds it, unless the active one is
    within ``1 + entry_band`` margins of it.
    """
    count = int(params[0])
    band, dwell = params[1], params[2]
    width = estimate.size
    size = (count + 1) * count * width
    at = 3
    own_low = params[at : at + size].reshape((count + 1, count, width))
    own_high = params[at + size : at + 2 * size].reshape((count + 1, count, width))
    entry_low = params[at + 2 * size : at + 3 * size].reshape((count + 1, count, width))
    entry_high = params[at + 3 * size : at + 4 * size].reshape(
        (count + 1, count, width)
    )
    margins = params[at + 4 * size : at + 5 * size].reshape((count + 1, count, width))
    scale = params[at + 5 * size : at + 5 * size + width]
    needs_contact = params[at + 5 * size + width : at + 5 * size + width + count]
    a = active + 1  # the tables' row
    top, below, above, higher, holds_active = _scan(
        estimate, active, own_low[a], own_high[a], entry_low[a], entry_high[a]
    )
    choice, reason, detail = -1, -1, -1
    if active < 0:  # the episode starts
        if top >= 0:
            choice, reason = top, REASON_START_CONTAINS
        else:
            choice = _nearest(estimate, active, own_low, own_high, margins, scale, band)
            reason = REASON_NEAREST
    elif not holds_active:
        memory[0] = -1.0
        detail = _tightest(estimate, own_low[a, active], own_high[a, active])
        if below >= 0:  # fall back down the chain
            choice, reason = below, REASON_LEFT_BELOW
        elif above >= 0:  # the active one cannot run on outside its domain
            choice, reason = above, REASON_LEFT_ABOVE
        else:
            choice = _nearest(estimate, active, own_low, own_high, margins, scale, band)
            reason, detail = REASON_NEAREST, -1
    elif higher < 0:
        memory[0] = -1.0
    else:  # the active funnel still applies: a higher one must earn the switch
        if higher != memory[0]:
            memory[0], memory[1] = float(higher), t
        if not (t - memory[1] + 1e-12 < dwell):
            memory[0] = -1.0
            choice, reason = higher, REASON_HIGHER
    touch = TOUCH_NONE
    into_contact = choice >= 0 and needs_contact[choice] > 0.5
    if into_contact and not (active >= 0 and needs_contact[active] > 0.5):
        touch = TOUCH_CONFIRM  # a handover into contact: where did it begin?
    if choice < 0:
        reason = -1
    return choice, reason, detail, touch


@numba.njit(cache=True, inline="always")
def _scan(estimate, active, own_low, own_high, entry_low, entry_high):
    """Which domains hold the estimate while ``active`` runs.

    ``(top, below, above, higher, holds_active)``: the highest funnel whose
    domain holds it, the highest below the active one, the highest above it,
    the highest above it whose domain holds it with the entry band (``-1``:
    none), and whether the active one's holds it.
    """
    top = below = above = higher = -1
    holds_active = False
    for k in range(own_low.shape[0]):
        if not _inside(estimate, own_low[k], own_high[k]):
            continue
        top = k
        if k == active:
            holds_active = True
        elif k < active:
            below = k
        else:
            above = k
            if _inside(estimate, entry_low[k], entry_high[k]):
                higher = k
    return top, below, above, higher, holds_active


@numba.njit(cache=True)
def _nearest(estimate, active, own_low, own_high, margins, scale, band):
    """Rule 5: no domain holds the estimate; the nearest (``-1``: the active one stays)."""
    a = active + 1
    nearest, least = 0, math.inf
    for k in range(own_low.shape[1]):
        v = _violation(estimate, own_low[a, k], own_high[a, k], margins[a, k], scale)
        if k == 0 or v < least:  # the first of the least, as argmin
            nearest, least = k, v
    if nearest == active:
        return -1
    if active >= 0:
        mine = _violation(
            estimate, own_low[a, active], own_high[a, active], margins[a, active], scale
        )
        if mine <= least + 1.0 + band:  # hysteresis: stays unless clearly farther
            return -1
    return nearest


def describe_rule(rule: Rule) -> dict[str, Any]:
    """Which rule decided, compiled or not (for the records)."""
    return {"rule": rule.name, "compiled": rule.compiled}
