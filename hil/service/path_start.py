"""The start posture of a known path, chosen when the path is loaded (hil.eiknn.start_search): for the path the
service is configured with (at start-up) and for one sent with ``hil ctl load`` (while it is validated, off the
cycle). The cycle then starts the policy network there (TrajectorySource.start_theta1)."""

from __future__ import annotations

import logging
import math

from hil.eiknn import Eiknn, PolicyNet
from hil.eiknn.start_search import StartChoice, search_start
from hil.leg.params import LEG, Leg
from hil.service.config import Config
from hil.service.path_energy import service_path
from hil.service.trajectory_source import TrajectorySource

log = logging.getLogger("hil.service")


def path_start(source: TrajectorySource, net: Eiknn | PolicyNet, config: Config, leg: Leg = LEG) -> StartChoice | None:
    """The start chosen for ``source`` along one pass of what the cycle follows (there and back for a looped line),
    or None where the start network's guess stands: ``control.start = "network"``, the DP planner (its plan has its
    own start), pure-network mode (no exact closure to roll out), the paper's network (no free start), or no
    candidate within the limits."""
    control = config.control
    if control.start != "searched" or control.planner != "network" or control.mode != "exact" \
            or not isinstance(net, PolicyNet):  # fmt: skip
        return None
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
