"""The start posture of a known path and the policy network's acceleration trim along it, chosen when the path is
loaded (hil.eiknn.start_search, hil.eiknn.trim_search): for the path the service is configured with (at start-up)
and for one sent with ``hil ctl load`` (while it is validated, off the cycle). The cycle then starts the policy
network there (TrajectorySource.start_theta1) and adds the trim to its answer at each sample (TrajectorySource.trim).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from hil.cycle.trajectory_source import TrajectorySource
from hil.eiknn import Eiknn, PolicyNet
from hil.eiknn.start_search import StartChoice, search_start
from hil.eiknn.trim_search import AccelTrim, search_trim
from hil.leg.params import LEG, Leg
from hil.service.config import Config
from hil.service.path_energy import sample_times, service_path

log = logging.getLogger("hil.service")

# Paths whose motion serves something other than least energy: the excite path of hil identify, whose signals are
# the point. The trim would only save energy, changing the motion the path was designed for, and its search hit
# its budget on the default 60 s path (45 s here, beyond hil ctl load's 30 s wait); the methods' energy on the path
# (control.energy_comparison) took 95 s for a figure with no use there. Neither runs for these; the start search
# does (2 s): it is where the network starts, as on any path.
FOR_SIGNALS = ("excite",)


def plan_path(source: TrajectorySource, net: Eiknn | PolicyNet, config: Config, leg: Leg = LEG) -> None:
    """Choose ``source``'s start (:func:`path_start`) and then its trim from that start (:func:`path_trim`)."""
    source.start_choice = path_start(source, net, config, leg)
    trim = path_trim(source, net, config, leg)
    source.set_trim(trim, None if trim is None else trim.at(_cycle_times(source)))


def _cycle_times(source: TrajectorySource) -> np.ndarray:
    """Time along one pass (service_path) of each control sample the cycle indexes."""
    return sample_times(source)[: len(source.samples)]


def _searches(net: Eiknn | PolicyNet, config: Config) -> bool:
    """Whether the network drives a known path through exact closure, where its rollouts can be searched: not for
    the DP planner (its plan has its own start), pure-network mode (no exact closure to roll out) or the paper's
    network (no free start, no acceleration to trim)."""
    control = config.control
    return control.planner == "network" and control.mode == "exact" and isinstance(net, PolicyNet)


def path_start(source: TrajectorySource, net: Eiknn | PolicyNet, config: Config, leg: Leg = LEG) -> StartChoice | None:
    """The start chosen for ``source`` along one pass of what the cycle follows (there and back for a looped line),
    or None where the start network's guess stands: ``control.start = "network"``, no search (_searches), or no
    candidate within the limits."""
    if config.control.start != "searched" or not _searches(net, config):
        return None
    assert isinstance(net, PolicyNet)
    choice = search_start(net, service_path(source.trajectory, source.loop), leg)
    if choice is None:  # the path's own check (check_commanded) says next what is wrong with it, if anything
        log.debug("start of %r: no rollout within the limits; the start network's guess stands", source.trajectory.name)
    else:
        saved = "" if choice.network_energy_J is None else \
            f", {100 * (1 - choice.energy_J / choice.network_energy_J):.1f} % less than from its guess"
        log.info("start of %r: hip %.1f° (the start network's guess %.1f°; %d rollouts in %.2f s%s)",
                 source.trajectory.name, math.degrees(choice.theta1), math.degrees(choice.network_theta1),
                 choice.candidates, choice.seconds, saved)  # fmt: skip
    return choice


def path_trim(source: TrajectorySource, net: Eiknn | PolicyNet, config: Config, leg: Leg = LEG) -> AccelTrim | None:
    """The acceleration trim for ``source`` from the start the cycle takes on it, checked at the control period, or
    None: ``control.trim = "none"``, no search (_searches), a path FOR_SIGNALS, or the untrimmed rollout leaves the
    limits."""
    if config.control.trim != "searched" or not _searches(net, config) or source.trajectory.source in FOR_SIGNALS:
        return None
    assert isinstance(net, PolicyNet)
    trim = search_trim(net, service_path(source.trajectory, source.loop), source.start_theta1, leg,
                       cycle_t=_cycle_times(source))  # fmt: skip
    if trim is None:
        log.debug("trim of %r: the network's own rollout leaves the limits; no trim", source.trajectory.name)
    else:
        log.info("trim of %r: %d of %d segments trimmed (peak %.1f rad/s²), %.1f %% less model-P energy than the "
                 "network alone from the same start (%d rollouts in %.2f s%s)", source.trajectory.name,
                 np.count_nonzero(trim.values), len(trim.values), float(np.max(np.abs(trim.values))),
                 100 * trim.saving, trim.rollouts, trim.seconds,
                 "" if trim.complete else "; the search's budget ran out first")  # fmt: skip
    return trim
