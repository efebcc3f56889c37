"""Planning pokes from what the robot believes: never from the truth.

A real robot knows its joint positions, its object models and a belief about
each in-hand pose (the nominal grasp, or the estimate so far). From those alone
this package turns a poke *target* on the tool into a *planned* poke: the probe
arm's configuration at a stand-off, the push direction, and how far the guarded
move may travel. The simulator (or a robot driver) then executes it; it does not
plan. Nothing here imports the simulator.

- :mod:`multiscope.planning.belief`   what the robot believes about each in-hand pose (:class:`PoseBelief`)
- :mod:`multiscope.planning.targets`  poke targets: the built-ins' named sets and candidates for any mesh
- :mod:`multiscope.planning.plan`     :func:`plan_poke`: a target and a belief -> a :class:`PlannedPoke`
- :mod:`multiscope.planning.choose`   choosing the next target for a mesh nobody tuned for
"""

from multiscope.planning.belief import AIMS, PoseBelief
from multiscope.planning.plan import PlannedPoke, PlanningScene, plan_poke
from multiscope.planning.targets import PokeTarget, named_targets

__all__ = ["AIMS", "PlannedPoke", "PlanningScene", "PokeTarget", "PoseBelief", "named_targets", "plan_poke"]
