"""The one incremental driver of :meth:`MultiScope.update`: a batch estimate, ``--follow`` and a poke session.

A :class:`Driver` holds the filter state between actions and feeds it the actions
of an episode as they are asked for (all at once for a batch estimate, the new
ones as a recorder adds them, one per poke in a :class:`~multiscope.session.PokeSession`).
Each action becomes an observation (:func:`~multiscope.estimator.observations.observations_from_episode`:
the joints by forward kinematics, the wrenches whitened by their stated noise); an
action whose wrenches show no contact is skipped and listed in ``skipped``; when the
episode records its stand-off, its path is evidence (:mod:`multiscope.estimator.free_space`):
the last estimate is replaced by its belief re-weighed on it (``from_miss``), and every
later update weighs it too. The
estimator itself is set up before (:func:`multiscope.estimator.api.make_estimator`);
its :meth:`~MultiScope.update` changes nothing it is given, so the driver is where
the state lives.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Callable

from multiscope.episode import Episode
from multiscope.errors import EpisodeError
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.free_space import FreeSweep, sweep_from_episode
from multiscope.estimator.multiscope import ActionEstimate, MultiScope
from multiscope.estimator.observations import observations_from_episode


log = logging.getLogger(__name__)


class Driver:
    """The estimator's state, fed action by action.

    Attributes:
        estimator: the :class:`MultiScope` (its objects, its configuration).
        state: the filter state after the last action fed.
        estimates: one :class:`ActionEstimate` per action used, in order.
        skipped: ``(action index, reason)`` for each action fed that gave no observation.
        initial_poses: arm -> the first action's starting population (the prior draws), once there is one.
    """

    def __init__(self, estimator: MultiScope, config: EstimatorConfig, source: str = "episode"):
        self.estimator, self.config, self.source = estimator, config, source
        self.state = estimator.init_state()
        self.estimates: list[ActionEstimate] = []
        self.skipped: list[tuple[int, str]] = []
        self.initial_poses = None

    @property
    def objects(self) -> dict:
        return self.estimator.objects

    def feed(self, episode: Episode, actions: list[int] | None = None, *,
             on_action: Callable[[int, ActionEstimate], None] | None = None,
             require_contact: bool = False) -> list[ActionEstimate]:
        """Update on ``actions`` of ``episode`` (0-based, in order; default all); returns their estimates.

        ``on_action(i, estimate)`` is called after each, ``i`` counting the estimates so far.

        Raises:
            ConfigError: an action index outside the episode.
            EpisodeError: with ``require_contact``, none of the actions made contact (nothing is updated).
        """
        skipped: list[tuple[int, str]] = []
        observations = observations_from_episode(episode, self.config, actions=actions, source=self.source,
                                                 skipped=skipped)
        if require_contact and not observations:
            raise EpisodeError(f"{self.source}: no action made contact "
                               f"({'; '.join(f'action {a + 1}: {why}' for a, why in skipped[:3])})")
        self.skipped.extend(skipped)
        for a, why in skipped:
            log.info("action %d skipped: %s", a + 1, why)
        out = []
        for ob in self._in_order(episode, actions, observations, skipped):
            if isinstance(ob, FreeSweep):  # a miss with its path recorded: evidence, not a measurement
                self.state, moved = self.estimator.note_miss(self.state, ob, self.estimates[-1] if self.estimates
                                                             else None)
                if moved is not None:  # the last action's belief, re-weighed: it stands in for that estimate
                    moved = dataclasses.replace(moved, action=self.estimates[-1].action)
                    if out and out[-1] is self.estimates[-1]:
                        out[-1] = moved
                    self.estimates[-1] = moved
                    log.info("action %d touched nothing: the belief after action %d re-weighed on its path",
                             ob.action + 1, moved.action + 1)
                continue
            self.state, estimate = self.estimator.update(self.state, ob)
            if self.initial_poses is None:
                self.initial_poses = self.state.initial_poses
            self.estimates.append(estimate)
            out.append(estimate)
            log.debug("action %d: updated in %.2f s (%s)", ob.action + 1, estimate.runtime_s,
                      ", ".join(f"{k} {v:.2f}" for k, v in estimate.stage_s.items()))
            if on_action is not None:
                on_action(len(self.estimates) - 1, estimate)
        return out

    def _in_order(self, episode: Episode, actions: list[int] | None, observations: list, skipped: list) -> list:
        """The observations, with each skipped action's free sweep (when it records one) in its place."""
        if not self.config.free_space or not skipped:
            return list(observations)
        chosen = list(range(episode.n_actions)) if actions is None else list(actions)
        missed = {a for a, _ in skipped}
        out, pending = [], list(observations)
        robot = episode.robot_config(source=self.source)
        for a in chosen:
            if pending and pending[0].action == a and a not in missed:
                out.append(pending.pop(0))
            elif a in missed:
                sweep = sweep_from_episode(episode, a, robot)
                if sweep is not None:
                    out.append(sweep)
        return out + pending
